"""How the controller is flown: the implementation model of issue 36.

The paper's loop is ideal: eq. (30) is evaluated continuously on the exact state, the virtual inputs
are unbounded and the controller's model is the plant. :class:`Implementation` says how a real loop
departs from that, one effect per field group, each switched on alone:

- sampled-data control: eq. (30) evaluated at ``control_rate_hz`` on the sampled state and held
  (zero-order hold), optionally ``delay_periods = 1`` period of computation delay;
- rotor limits through eq. (4): ``thrust_to_weight`` sets Ω_max (:func:`lbcs_jax.rotors.omega_max_squared`),
  with eq. (4)'s constants ``k_F`` and ``k_M``;
- model mismatch: the plant's m, I_x, I_y, I_z, l and κ_i are the controller's times the ``*_factor`` fields;
- disturbances: a constant ``wind`` force, seeded band-limited ``gust_*`` forces and seeded ``noise_std``
  on the sampled state.

Its defaults are the paper's ideal loop, so :func:`lbcs_jax.sampled.simulate_implemented` with
``Implementation()`` is :func:`lbcs_jax.simulate` bit for bit. The choices behind the fields the paper
does not give are in docs/paper-notes.md ("The implemented loop").

An ``Implementation`` is a ``NamedTuple`` pytree: it validates itself when built from concrete values
(``ValueError`` naming the field), and numeric leaves may carry a common leading batch axis for
``jax.vmap`` (per-sample implementations). ``None`` fields (continuous control, unlimited rotors, the
controller's K_F/K_M) are part of the tree's structure and must agree across a batch.
"""

from typing import NamedTuple

import jax
import numpy as np

GUST_COMPONENTS = 8
"""Number of seeded sinusoids per axis in the gust force (:func:`lbcs_jax.sampled.gust_force`)."""


class _Fields(NamedTuple):
    control_rate_hz: object = None
    delay_periods: object = 0
    thrust_to_weight: object = None
    k_F: object = None
    k_M: object = None
    m_factor: object = 1.0
    inertia_factor: object = (1.0, 1.0, 1.0)
    l_factor: object = 1.0
    kappa_factor: object = (1.0,) * 6
    wind: object = (0.0, 0.0, 0.0)
    gust_amplitude: object = 0.0
    gust_bandwidth_hz: object = 1.0
    noise_std: object = (0.0,) * 12
    seed: object = 0


_DEFAULTS = _Fields()
# trailing shape, and the admissible range: "pos" > 0, "nonneg" >= 0, "delay" 0 or 1, "seed" integer in [0, 2^32)
_SPEC = {
    "control_rate_hz": ((), "pos"),
    "delay_periods": ((), "delay"),
    "thrust_to_weight": ((), "pos"),
    "k_F": ((), "pos"),
    "k_M": ((), "pos"),
    "m_factor": ((), "pos"),
    "inertia_factor": ((3,), "pos"),
    "l_factor": ((), "pos"),
    "kappa_factor": ((6,), "nonneg"),
    "wind": ((3,), "any"),
    "gust_amplitude": ((), "nonneg"),
    "gust_bandwidth_hz": ((), "pos"),
    "noise_std": ((12,), "nonneg"),
    "seed": ((), "seed"),
}
_OPTIONAL = ("control_rate_hz", "thrust_to_weight", "k_F", "k_M")
_INTEGER = ("delay_periods", "seed")


def _is_user_value(v) -> bool:
    return isinstance(v, int | float | list | tuple | np.ndarray | np.number) and not isinstance(v, bool)


def _concrete(v) -> bool:
    return isinstance(v, np.ndarray | np.number | int | float) or (
        isinstance(v, jax.Array) and not isinstance(v, jax.core.Tracer)
    )


def _convert(name: str, v):
    """A user value as a numpy array of the field's dtype (float64, or int64 for the integer fields)."""
    if isinstance(v, bool) or isinstance(v, np.bool_):
        raise ValueError(f"implementation.{name} must be a number, got {v!r}")
    a = np.asarray(v)
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"implementation.{name} must be real numbers, got {v!r}")
    if name in _INTEGER:
        if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise ValueError(f"implementation.{name} must be an integer, got {v!r}")
        return a.astype(np.int64)
    if np.issubdtype(a.dtype, np.floating) and a.dtype.itemsize < 8:
        raise ValueError(f"implementation.{name} has dtype {a.dtype}; lbcs_jax computes in float64 only")
    return a.astype(np.float64)


def _validate(imp) -> None:
    batch = {}
    for name, (shape, rule) in _SPEC.items():
        v = getattr(imp, name)
        if v is None:
            if name not in _OPTIONAL:
                raise ValueError(f"implementation.{name} must be given (None is not allowed)")
            continue
        a = np.asarray(v)
        if a.ndim < len(shape) or a.shape[a.ndim - len(shape) :] != shape:
            raise ValueError(f"implementation.{name} must have trailing shape {shape}, got {a.shape}")
        batch[name] = a.shape[: a.ndim - len(shape)]
        if not np.all(np.isfinite(a)):
            raise ValueError(f"implementation.{name} must be finite, got {a.ravel()[~np.isfinite(a.ravel())][0]}")
        bad = {
            "pos": a <= 0,
            "nonneg": a < 0,
            "delay": (a != 0) & (a != 1),
            "seed": (a < 0) | (a >= 2**32),
            "any": np.zeros(a.shape, bool),
        }[rule]
        if np.any(bad):
            what = {"pos": "> 0", "nonneg": ">= 0", "delay": "0 or 1", "seed": "in [0, 2**32)"}[rule]
            raise ValueError(f"implementation.{name} must be {what}, got {a[bad].ravel()[0]}")
    if len(set(batch.values())) > 1:
        raise ValueError(f"implementation leaves must share one batch shape, got {batch}")


class Implementation(_Fields):
    """How eq. (30) is flown; the defaults are the paper's ideal loop.

    Build it with keywords (``Implementation(control_rate_hz=500, thrust_to_weight=2)``); it converts
    numbers to float64 numpy arrays (``delay_periods`` and ``seed`` to int64) and checks itself; a wrong
    value raises a one-line ``ValueError`` naming the field. ``_replace`` checks too.

    Attributes:
        control_rate_hz: rate f at which eq. (30) is evaluated on the sampled state and held
            (zero-order hold), Hz, > 0; shape ``()``. ``None`` (default): continuous control, the
            paper's loop (then no other effect may be on).
        delay_periods: 0 (default) or 1: the input held over period k is computed from the sample of
            period k − 1 (one period of computation delay; the first period uses the first sample).
        thrust_to_weight: 4 K_F Ω_max² / (m g) with the plant's m, > 0; shape ``()``. ``None``
            (default): no rotor map, unbounded virtual inputs. Otherwise the command goes through
            eq. (4) and each Ω_i² is clipped to [0, Ω_max²] (:func:`lbcs_jax.rotors.deliver`).
        k_F: eq. (4)'s force constant K_F (N s²), > 0. ``None`` (default): ``params.physical.k_F``.
        k_M: eq. (4)'s torque constant K_M (N m s²), > 0. ``None`` (default): ``params.physical.k_M``.
        m_factor: plant mass = controller's m × m_factor, > 0; shape ``()``.
        inertia_factor: plant (I_x, I_y, I_z) = controller's × these, > 0; shape ``(3,)``.
        l_factor: plant half length l = controller's × l_factor, > 0; shape ``()``.
        kappa_factor: plant κ1..κ6 = controller's × these, >= 0; shape ``(6,)``.
        wind: constant external force in the earth frame (N), shape ``(3,)``, added to the
            translational equations of eq. (6) as wind/m.
        gust_amplitude: rms per axis of the gust force (N), >= 0; shape ``()``; 0 (default): none.
        gust_bandwidth_hz: the gusts' frequencies are drawn uniformly in (0, gust_bandwidth_hz], Hz, > 0.
        noise_std: standard deviation of the Gaussian noise added to each sampled state entry, in the
            units of eq. (5)'s state, >= 0; shape ``(12,)``.
        seed: seed of the gusts and the noise, integer in [0, 2**32).
    """

    __slots__ = ()

    def __new__(cls, *args, **kwargs):
        fields = _Fields(*args, **kwargs)
        values = tuple(fields)
        if all(v is None or _is_user_value(v) or _concrete(v) for v in values):
            conv = [
                None if v is None else (_convert(n, v) if _is_user_value(v) else v)
                for n, v in zip(_Fields._fields, values, strict=True)
            ]
            self = super().__new__(cls, *conv)
            _validate(self)
            return self
        # traced leaves: checked where the caller built them (outside jit)
        return super().__new__(cls, *values)

    @classmethod
    def _make(cls, iterable):
        return cls(*iterable)

    def _replace(self, **changes):
        bad = set(changes) - set(self._fields)
        if bad:
            raise ValueError(f"unknown implementation field(s) {sorted(bad)}; valid: {self._fields}")
        return type(self)(**{**self._asdict(), **changes})

    def __replace__(self, **changes):
        return self._replace(**changes)

    def effects(self) -> tuple[str, ...]:
        """Names of the fields that differ from the ideal loop's defaults (concrete values only)."""
        out = []
        for name in self._fields:
            v, d = getattr(self, name), getattr(_DEFAULTS, name)
            if (v is None) != (d is None):
                out.append(name)
            elif v is not None and not np.array_equal(np.asarray(v), np.broadcast_to(np.asarray(d), np.shape(v))):
                out.append(name)
        return tuple(out)

    def is_ideal(self) -> bool:
        """Whether every field has its default: the paper's loop, which :mod:`lbcs_jax.simulate` integrates."""
        return not self.effects()

    def __repr__(self) -> str:
        try:
            eff = self.effects()
        except Exception:  # traced leaves: no values to show
            return "Implementation(traced)"
        if not eff:
            return "Implementation(ideal)"
        parts = []
        for name in eff:
            a = np.asarray(getattr(self, name))
            if a.ndim > len(_SPEC[name][0]):
                parts.append(f"{name}=batch {a.shape}")
            elif a.ndim == 0:
                parts.append(f"{name}={a.item():g}")
            else:
                parts.append(f"{name}=({', '.join(f'{x:g}' for x in a.ravel())})")
        return f"Implementation({', '.join(parts)})"


# jax rebuilds the tree from its leaves (tracers, batched arrays, in_axes specs) without the checks of
# __new__: those ran when the user built it.
jax.tree_util.register_pytree_node(
    Implementation,
    lambda imp: (tuple(imp), None),
    lambda _, children: tuple.__new__(Implementation, children),
)
