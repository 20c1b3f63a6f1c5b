"""Parameters and gains as pytrees, their validation, and the paper's two scenarios.

All containers are ``NamedTuple`` pytrees of float64 arrays, so a batch of samples can
carry per-sample values under ``jax.vmap`` (give every leaf a leading batch axis).
Vector-valued groups are stored as arrays: ``gains.delta[0]`` is the paper's δ1.

Validation (:func:`validate_params`, :func:`validate_state`) runs outside ``jit`` on
concrete values and raises ``ValueError`` naming the offending field.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._precision import as_f64

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "v", "w", "u", "q", "p", "r")
"""State order of paper eq. (5): position (m), Euler angles (rad), translational
velocities (m/s) and angular rates (rad/s)."""

CONTROL_NAMES = ("U1x", "U1y", "U1z", "U2", "U3", "U4")
"""Virtual inputs of eq. (6): three thrust components (N), two torques/l (N) and a yaw
torque (N m); see eq. (30)."""


class Physical(NamedTuple):
    """Physical constants of the plant, eq. (3)/(6).

    Attributes:
        m: mass (kg), shape ``()``.
        l: half length of the quadrotor (m), shape ``()``.
        g: gravitational acceleration (m/s²), shape ``()``.
        Ix, Iy, Iz: moments of inertia (kg m²), shape ``()`` each.
        kappa: drag coefficients κ1..κ6 (N s/m), shape ``(6,)``.
        k_F: rotor force constant K_F of eq. (4) (N s²), shape ``()``; not in the paper.
        k_M: rotor torque constant K_M of eq. (4) (N m s²), shape ``()``; not in the paper.
        thrust_max: largest collective thrust U1 a real vehicle can give (N), shape ``()``;
            used by the physical single-thrust model and the realizability flags.
    """

    m: jax.Array
    l: jax.Array
    g: jax.Array
    Ix: jax.Array
    Iy: jax.Array
    Iz: jax.Array
    kappa: jax.Array
    k_F: jax.Array
    k_M: jax.Array
    thrust_max: jax.Array


class Limits(NamedTuple):
    """Bounds defining the artificial obstacles, eqs. (11)–(19).

    Attributes:
        angle_max: (φmax, θmax, ψmax) in rad, shape ``(3,)``; 0 < φmax, θmax < π/2 and
            0 < ψmax < π (section III-B.1).
        vel_max: (vmax, wmax, umax, qmax, pmax, rmax) in m/s and rad/s, shape ``(6,)``.
    """

    angle_max: jax.Array
    vel_max: jax.Array


class Target(NamedTuple):
    """Target sphere of Definition 2.

    Attributes:
        tau: centre (τ1, τ2, τ3) in m, shape ``(3,)``.
        radius: r_τ in m, shape ``()``. Used only for the outcome label, not by the
            controller.
    """

    tau: jax.Array
    radius: jax.Array


class Gains(NamedTuple):
    """Control/tuning parameters of section IV.

    Attributes:
        xi: ξ1..ξ3, angle-barrier gains, shape ``(3,)``.
        gamma: γ1..γ6, velocity-barrier gains, shape ``(6,)``.
        delta: δ1..δ6, convergence gains of eqs. (23)–(28), shape ``(6,)``.
        eps: ε of the auxiliary function G, eq. (21), shape ``()``.
    """

    xi: jax.Array
    gamma: jax.Array
    delta: jax.Array
    eps: jax.Array


class Params(NamedTuple):
    """Everything the model and controller need."""

    physical: Physical
    limits: Limits
    target: Target
    gains: Gains


class Scenario(NamedTuple):
    """A preset: parameters, initial state ``x0`` (12,) and horizon ``t1`` (s)."""

    name: str
    params: Params
    x0: jax.Array
    t1: float


PARAM_SHAPES = {
    "physical": {
        "m": (),
        "l": (),
        "g": (),
        "Ix": (),
        "Iy": (),
        "Iz": (),
        "kappa": (6,),
        "k_F": (),
        "k_M": (),
        "thrust_max": (),
    },
    "limits": {"angle_max": (3,), "vel_max": (6,)},
    "target": {"tau": (3,), "radius": ()},
    "gains": {"xi": (3,), "gamma": (6,), "delta": (6,), "eps": ()},
}
"""The shape of every leaf of :class:`Params`, by group and field: what :func:`make_params` checks and
what a sweep config's per-sample parameter tables are read against (:func:`~lbcs_jax.config_checks.check_params_table`,
:func:`~lbcs_jax.config_checks.check_gains_table`)."""

_GROUP_TYPES = {"physical": Physical, "limits": Limits, "target": Target, "gains": Gains}
# Quantities that must be strictly positive (kappa may be zero: drag-free plant).
_POSITIVE = {
    "physical": ("m", "l", "g", "Ix", "Iy", "Iz", "k_F", "k_M", "thrust_max"),
    "limits": ("angle_max", "vel_max"),
    "target": ("radius",),
    "gains": ("xi", "gamma", "delta", "eps"),
}
_SYMBOLS = {
    "kappa": "κ",
    "xi": "ξ",
    "gamma": "γ",
    "delta": "δ",
    "angle_max": ("φmax", "θmax", "ψmax"),
    "vel_max": ("vmax", "wmax", "umax", "qmax", "pmax", "rmax"),
    "tau": "τ",
}


def _label(field: str, idx) -> str:
    """Human name of one entry, e.g. ``gains.delta[2] (δ3)``."""
    group, name = field.split(".")
    if not idx:
        return field
    sym = _SYMBOLS.get(name)
    i = idx[-1]
    if isinstance(sym, tuple):
        s = sym[i]
    elif sym is not None:
        s = f"{sym}{i + 1}"
    else:
        s = None
    where = "[" + ", ".join(str(j) for j in idx) + "]"
    return f"{field}{where}" + (f" ({s})" if s else "")


def _is_concrete(tree) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


def validate_params(params: Params) -> Params:
    """Check shapes, finiteness and the paper's admissible ranges; return ``params``.

    Leaves may carry common leading batch axes (per-sample parameters for ``vmap``);
    only the trailing shape is prescribed.

    Raises:
        TypeError: ``params`` is not a :class:`Params` of the right groups.
        ValueError: naming the field, for a wrong trailing shape, a non-finite value, a
            non-positive mass, length, inertia, limit, radius or gain, a negative drag
            coefficient, φmax or θmax ≥ π/2, or ψmax ≥ π.
    """
    if not isinstance(params, Params):
        raise TypeError(f"expected lbcs_jax.Params, got {type(params).__name__}")
    if not _is_concrete(params):
        return params  # inside jit/vmap tracing: validated by the caller outside
    for group, shapes in PARAM_SHAPES.items():
        sub = getattr(params, group)
        if not isinstance(sub, _GROUP_TYPES[group]):
            raise TypeError(f"params.{group} must be {_GROUP_TYPES[group].__name__}")
        for name, shape in shapes.items():
            field = f"{group}.{name}"
            a = np.asarray(getattr(sub, name))
            if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
                raise ValueError(f"{field} must be real numbers, got dtype {a.dtype}")
            if np.issubdtype(a.dtype, np.floating) and a.dtype.itemsize < 8:
                # as for states (as_f64): an upcast would hide that the values already lost digits
                raise ValueError(f"{field} has dtype {a.dtype}; lbcs_jax computes in float64 only")
            if a.shape[a.ndim - len(shape) :] != shape or a.ndim < len(shape):
                raise ValueError(f"{field} must have trailing shape {shape}, got {a.shape}")
            bad = ~np.isfinite(a)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                raise ValueError(f"{_label(field, idx)} must be finite, got {a[idx]}")
            if name in _POSITIVE[group]:
                bad = a <= 0
                what = "must be > 0"
            elif name == "kappa":
                bad = a < 0
                what = "must be >= 0"
            else:
                bad = np.zeros(a.shape, bool)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                raise ValueError(f"{_label(field, idx)} {what}, got {a[idx]}")
    # Leading batch shapes must agree across leaves (broadcasting is not implied).
    batch = {
        f"{g}.{n}": np.shape(getattr(getattr(params, g), n))[: np.ndim(getattr(getattr(params, g), n)) - len(s)]
        for g, ss in PARAM_SHAPES.items()
        for n, s in ss.items()
    }
    if len(set(batch.values())) > 1:
        raise ValueError(f"all parameter leaves must share one batch shape, got {batch}")
    amax = np.asarray(params.limits.angle_max)
    bounds = (np.pi / 2, np.pi / 2, np.pi)
    names = ("< π/2", "< π/2", "< π")
    for i in range(3):
        bad = amax[..., i] >= bounds[i]
        if bad.any():
            raise ValueError(
                f"{_label('limits.angle_max', (i,))} must be {names[i]} (section III-B.1), "
                f"got {amax[..., i][bad].ravel()[0]}"
            )
    return params


def require_one_set(params: Params, func: str) -> None:
    """Refuse a batch of parameter sets (leaves with a leading batch axis) for ``func``, which takes one.

    Raises:
        ValueError: naming ``func``, the batch shape and what takes a batch.
    """
    batch = np.shape(params.gains.eps)
    if batch:
        raise ValueError(
            f"{func} takes one parameter set, got a batch of shape {batch} (params.gains.eps); for one "
            "parameter set per start use lbcs_jax.sweep or jax.vmap(lbcs_jax.simulate_batchable)"
        )


def validate_state(x0, params: Params, *, name: str = "x0") -> jax.Array:
    """Check that ``x0`` (..., 12) is finite and strictly inside D(L); return it as float64.

    D(L) is the open set where every S_s > 0 and D_d > 0 (section IV-A), i.e.
    |angle_i| < angle_max_i and |velocity_i| < vel_max_i.

    Raises:
        TypeError: complex or non-numeric entries (a cast would drop the imaginary part silently),
            or float32 and narrower.
        ValueError: wrong shape, non-finite entry, or a bound violated (named).
    """
    dtype = getattr(x0, "dtype", None)
    if dtype is None:
        try:
            dtype = np.asarray(x0).dtype
        except (TypeError, ValueError):  # e.g. a list of tracers: as_f64 decides
            dtype = np.float64
    real = jnp.issubdtype(dtype, jnp.bool_) or jnp.issubdtype(dtype, jnp.integer) or jnp.issubdtype(dtype, jnp.floating)
    if not real:  # complex, strings, objects: a cast to float64 would drop or garble them
        raise TypeError(f"{name} has dtype {jnp.dtype(dtype)}; states are real numbers (float64)")
    x0 = as_f64(x0, name)
    if not _is_concrete(x0) or not _is_concrete(params):
        return x0
    a = np.asarray(x0)
    if a.ndim < 1 or a.shape[-1] != 12:
        raise ValueError(f"{name} must have shape (..., 12) in the order {STATE_NAMES}, got {a.shape}")
    if not np.isfinite(a).all():
        i = int(np.argwhere(~np.isfinite(a))[0][-1])
        raise ValueError(f"{name}[{i}] ({STATE_NAMES[i]}) must be finite")
    amax = np.asarray(params.limits.angle_max)
    vmax = np.asarray(params.limits.vel_max)
    for k in range(3):
        bad = np.abs(a[..., 3 + k]) >= amax[..., k]
        if bad.any():
            raise ValueError(
                f"{name} is outside D(L): |{STATE_NAMES[3 + k]}| = {np.abs(a[..., 3 + k])[bad].ravel()[0]} "
                f">= {_SYMBOLS['angle_max'][k]} = {np.broadcast_to(amax[..., k], bad.shape)[bad].ravel()[0]}"
            )
    for k in range(6):
        bad = np.abs(a[..., 6 + k]) >= vmax[..., k]
        if bad.any():
            raise ValueError(
                f"{name} is outside D(L): |{STATE_NAMES[6 + k]}| = {np.abs(a[..., 6 + k])[bad].ravel()[0]} "
                f">= {_SYMBOLS['vel_max'][k]} = {np.broadcast_to(vmax[..., k], bad.shape)[bad].ravel()[0]}"
            )
    return x0


def _f(a, name: str):
    return as_f64(a, name)


def make_params(
    *,
    m=2.0,
    l=0.2,
    g=9.8,
    Ix=4.856e-3,
    Iy=4.856e-3,
    Iz=4.856e-2,
    kappa=(0.01, 0.01, 0.01, 0.012, 0.012, 0.012),
    k_F=1.36e-5,
    k_M=2.2e-7,
    thrust_max=None,
    angle_max=(np.pi / 4, np.pi / 4, np.pi / 2),
    vel_max=(1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
    tau=(0.0, 0.0, 85.0),
    radius=1.0,
    xi=(50.0, 50.0, 50.0),
    gamma=(0.5, 0.5, 1e-6, 50.0, 50.0, 50.0),
    delta=(0.01, 0.05, 1000.0, 2.0, 1.0, 5.0),
    eps=1e-12,
) -> Params:
    """Build and validate :class:`Params`; defaults are the paper's Table 1.

    Values not given by the paper — ``angle_max``, ``radius``, ``k_F``, ``k_M`` and
    ``thrust_max`` (default 2·m·g) — and the reading of Table 1's κ entry are explained in
    ``docs/paper-notes.md``.
    """
    if thrust_max is None:
        thrust_max = 2.0 * np.asarray(m) * np.asarray(g)
    p = Params(
        physical=Physical(
            m=_f(m, "physical.m"),
            l=_f(l, "physical.l"),
            g=_f(g, "physical.g"),
            Ix=_f(Ix, "physical.Ix"),
            Iy=_f(Iy, "physical.Iy"),
            Iz=_f(Iz, "physical.Iz"),
            kappa=_f(kappa, "physical.kappa"),
            k_F=_f(k_F, "physical.k_F"),
            k_M=_f(k_M, "physical.k_M"),
            thrust_max=_f(thrust_max, "physical.thrust_max"),
        ),
        limits=Limits(angle_max=_f(angle_max, "limits.angle_max"), vel_max=_f(vel_max, "limits.vel_max")),
        target=Target(tau=_f(tau, "target.tau"), radius=_f(radius, "target.radius")),
        gains=Gains(
            xi=_f(xi, "gains.xi"),
            gamma=_f(gamma, "gains.gamma"),
            delta=_f(delta, "gains.delta"),
            eps=_f(eps, "gains.eps"),
        ),
    )
    return validate_params(p)


# Table 1: initial state (position at the origin, level, v = w = u = 0.5 m/s, at rest in rotation).
_X0_TABLE1 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0)
_TABLE2 = dict(
    kappa=(0.01,) * 6,
    tau=(50.0, 90.0, 85.0),
    xi=(100.0, 100.0, 100.0),
    gamma=(1.0, 2.0, 0.5, 100.0, 100.0, 100.0),
    delta=(0.1, 0.2, 0.05, 2.0, 1.0, 0.5),
)


def scenario(n: int, t1: float = 300.0, **overrides) -> Scenario:
    """The paper's simulation presets.

    Args:
        n: 1 (Table 1, vertical take-off and hover) or 2 (Table 2 overriding Table 1).
        t1: horizon in s; the paper's figures run to 300 s.
        **overrides: any keyword of :func:`make_params` (e.g. ``angle_max=(0.3, 0.3, 1.0)``).

    Returns:
        :class:`Scenario` with validated params and ``x0`` (12,) inside D(L).
    """
    if n == 1:
        kw = {}
    elif n == 2:
        kw = dict(_TABLE2)
    else:
        raise ValueError(f"scenario must be 1 or 2 (paper Tables 1 and 2), got {n!r}")
    kw.update(overrides)
    params = make_params(**kw)
    x0 = validate_state(jnp.asarray(_X0_TABLE1), params)
    if not t1 > 0:
        raise ValueError(f"t1 must be > 0, got {t1}")
    return Scenario(name=f"scenario{n}", params=params, x0=x0, t1=float(t1))
