"""Closed-loop simulation with diffrax, with an honest outcome label per trajectory.

:func:`simulate` integrates eq. (31) (sign-corrected, :func:`~lbcs_jax.paper.closed_loop`) and
checks the result against what the paper's theory guarantees: the state stays in D(L)
and L does not increase (eq. 29). Every way a trajectory can fail comes back as a label
(:data:`OUTCOMES`), never as an exception that kills a batch and never as a silent NaN.
The core (:func:`simulate_batchable`) is pure, so it can be ``jit``-ed and ``vmap``-ed
over initial states and per-sample parameters.
"""

from types import MappingProxyType
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from . import crossing
from ._precision import as_f64, require_x64
from .formulation import FORMULATIONS
from .mirror import DEFAULT_RADIUS
from .outcomes import (  # re-exported: simulate's labels (lb.OUTCOMES, lbcs_jax.simulate.CONVERGED)
    CONVERGED,
    EVENT_OCCURRED,
    LEFT_DOMAIN,
    LYAPUNOV_INCREASE,
    MAX_STEPS,
    MAX_STEPS_REACHED,
    NONFINITE,
    NOT_CONVERGED,
    OUTCOMES,
    SOLVER_FAILED,
    SUCCESSFUL,
    UNRESOLVED,
    result_code,
)
from .params import Params, require_one_set, validate_params, validate_state

LATERAL_MODES = ("full", "mirror")
"""Values of ``Settings.lateral``: the full lateral motion, or the mirror model inside the crossings."""

SOLVERS = {
    "kvaerno5": diffrax.Kvaerno5,
    "kvaerno3": diffrax.Kvaerno3,
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
}
"""diffrax solvers accepted by ``simulate(solver=...)``, implicit (Kvaerno) or explicit."""

_CROSSING_TABLEAUS = MappingProxyType({f"sundman_{name}": t for name, t in crossing.TABLEAUS.items()})
CROSSING_SOLVERS = tuple(_CROSSING_TABLEAUS)
"""Solvers of :mod:`lbcs_jax.crossing` (not diffrax): Dormand–Prince 5(4) or Prince–Dormand 8(7) in a
Sundman time with errors measured against the distance to the target — the ones that integrate through
the target crossing.
Barrier-type formulations only; a sweep runs them in persistent lanes (:mod:`lbcs_jax.crossing_lanes`;
with the mirror model vmapped, in groups of ``lanes``); not reverse-differentiable."""

SOLVER_NAMES = tuple(sorted(SOLVERS)) + CROSSING_SOLVERS
"""Every name accepted by ``simulate(solver=...)``."""

ADJOINTS = {
    "recursive": diffrax.RecursiveCheckpointAdjoint,
    "forward": diffrax.ForwardMode,
}
"""Names accepted by ``Settings.adjoint``: how derivatives through the solve are taken.
``recursive`` (diffrax's default: reverse mode with recursive checkpointing; for
``jax.grad``) or ``forward`` (forward mode; for ``jax.jvp``/``jax.jacfwd`` — cheaper when
few parameters are differentiated, see :mod:`lbcs_jax.tune`). Forward values are identical."""


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float | np.floating)


def _check_settings(s) -> None:
    """The checks a :class:`Settings` runs on itself when it is built."""
    if not isinstance(s.formulation, str) or s.formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {sorted(FORMULATIONS)}, got {s.formulation!r}")
    if not isinstance(s.solver, str) or s.solver not in SOLVER_NAMES:
        raise ValueError(f"solver must be one of {list(SOLVER_NAMES)}, got {s.solver!r}")
    if s.solver in CROSSING_SOLVERS and s.formulation == "natural":
        raise ValueError(
            f"solver {s.solver!r} needs error coordinates: formulation 'barrier' or 'physical' "
            "(with 'natural', name a diffrax solver, e.g. solver='kvaerno5')"
        )
    if not isinstance(s.lateral, str) or s.lateral not in LATERAL_MODES:
        raise ValueError(f"lateral must be one of {list(LATERAL_MODES)}, got {s.lateral!r}")
    if s.lateral == "mirror" and s.solver not in CROSSING_SOLVERS:
        raise ValueError(f"lateral='mirror' needs a crossing solver ({', '.join(CROSSING_SOLVERS)}), got {s.solver!r}")
    if s.lateral == "mirror" and s.formulation != "barrier":
        raise ValueError(
            f"lateral='mirror' is the paper's closed loop's (formulation 'barrier'), got {s.formulation!r}: the "
            "mirror law is not derived for the physical single-thrust model"
        )
    if not _is_number(s.mirror_radius) or not s.mirror_radius > 0:
        raise ValueError(f"mirror_radius must be a number > 0 (m), got {s.mirror_radius!r}")
    if not isinstance(s.adjoint, str) or s.adjoint not in ADJOINTS:
        raise ValueError(f"adjoint must be one of {sorted(ADJOINTS)}, got {s.adjoint!r}")
    for k in ("n_save", "max_steps"):
        v = getattr(s, k)
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ValueError(f"{k} must be an integer, got {v!r}")
    if s.n_save < 2 or s.max_steps < 1:
        raise ValueError("n_save must be >= 2 and max_steps >= 1")
    for k in (
        "rtol",
        "atol",
        "lyap_rtol",
        "lyap_atol",
        "speed_tol",
        "rate_tol",
        "verify_atol",
        "verify_rtol",
        "verify_L_rtol",
    ):
        v = getattr(s, k)
        positive = k in ("rtol", "atol")  # the step control divides by them
        if not _is_number(v) or not (v > 0 if positive else v >= 0):
            raise ValueError(f"{k} must be a number {'>' if positive else '>='} 0, got {v!r}")
    if not _is_number(s.angle_tol_frac) or not 0 <= s.angle_tol_frac < 1:
        raise ValueError(f"angle_tol_frac must be a number in [0, 1), got {s.angle_tol_frac!r}")
    for k in ("pcoeff", "icoeff"):
        v = getattr(s, k)
        if v is not None and (not _is_number(v) or not 0 <= v <= 2):
            raise ValueError(f"{k} must be None or a number in [0, 2], got {v!r}")
    if s.icoeff is not None and not s.icoeff > 0:
        raise ValueError("icoeff must be > 0 (with icoeff = 0 the step size never adapts to the error)")
    for k in ("newton_rtol", "newton_atol"):
        v = getattr(s, k)
        if v is not None and (not _is_number(v) or not v > 0):
            raise ValueError(f"{k} must be None or a number > 0, got {v!r}")


DEFAULT_SOLVER = MappingProxyType({"barrier": "sundman_dp5", "physical": "sundman_dp5", "natural": "kvaerno5"})
"""The solver a :class:`Settings` gets when none is named, per formulation, by measurement
(docs/performance.md, "Choosing the defaults"): in error coordinates the crossing solver, the only
one that integrates faithfully through a target crossing with lateral offsets (every start of the
paper's Table 1 gains makes one), and near the fastest on the stiff benchmark workload while
Kvaerno5 is far slower on the benign one. In the paper's coordinates, where it is refused, Kvaerno5."""


class _SettingsFields(NamedTuple):
    formulation: str = "barrier"
    solver: str | None = None
    rtol: float = 1e-8
    atol: float = 1e-10
    pcoeff: float | None = None
    icoeff: float | None = None
    newton_rtol: float | None = None
    newton_atol: float | None = None
    max_steps: int = 200_000
    n_save: int = 601
    lyap_rtol: float = 1e-6
    lyap_atol: float = 1e-9
    speed_tol: float = 0.05
    rate_tol: float = 0.05
    angle_tol_frac: float = 0.5
    verify_atol: float = 1e-6
    verify_rtol: float = 1e-6
    verify_L_rtol: float = 1e-3
    adjoint: str = "recursive"
    lateral: str = "full"
    mirror_radius: float = DEFAULT_RADIUS


class Settings(_SettingsFields):
    """Numerical settings of :func:`simulate` (hashable: static under ``jit``).

    A ``Settings`` checks itself when it is built (and on ``_replace``): an unknown solver,
    a tolerance ≤ 0 or a non-integer step cap raises ``ValueError`` naming the field, so an
    invalid value never reaches an integration.

    Attributes:
        formulation: key of :data:`~lbcs_jax.formulation.FORMULATIONS`: ``"barrier"``
            (error + tanh-velocity coordinates, the default: faithful where the velocities
            hug their bounds) or ``"natural"`` (the paper's coordinates, for reference).
        solver: key of :data:`SOLVERS` (diffrax) or one of :data:`CROSSING_SOLVERS`
            (``"sundman_dp5"``, ``"sundman_dp8"``: :mod:`lbcs_jax.crossing`, the ones that integrate
            through the target crossing; see docs/numerics.md). ``None``
            (default): :data:`DEFAULT_SOLVER` of the formulation, filled in when the settings are
            built; changing only the formulation with ``_replace`` moves a defaulted solver along.
        rtol, atol: step-size controller tolerances (default 1e-8, 1e-10: the benchmark's and
            ``lbcs reproduce``'s, where the crossing solver's vertical channel agrees with the
            extended-precision reference).
        pcoeff, icoeff: the ``PIDController``'s proportional and integral coefficients (diffrax
            solvers). ``None`` (default): the solver's measured default (:func:`step_control`):
            (0.3, 0.4), a PI controller, for the implicit solvers; (0, 1), the plain integral
            controller, for the explicit ones, where a PI controller barely changes the steps.
        newton_rtol, newton_atol: tolerances of the implicit solvers' Newton (chord)
            iteration, with its own (max) norm (``VeryChord``). ``None`` (default): the measured
            1e-5 and 1e-7. With diffrax's default (the step's own tolerances) the chord iteration
            reports divergence from round-off on the stiff δ3 = 1000 workload and Kvaerno5 rejects
            many of its steps; looser Newton tolerances with the PI controller take several times
            fewer steps at the same error against a tight reference (benchmarks/throughput.py,
            docs/performance.md). Set ``newton_rtol=rtol, newton_atol=atol`` for diffrax's
            tolerances. Ignored by explicit solvers.
        max_steps: cap on solver steps; reaching it gives the ``max_steps`` label.
        n_save: number of equally spaced output times in [t0, t1].
        lyap_rtol, lyap_atol: a rise of L above its running minimum of more than
            ``lyap_atol + lyap_rtol·|running min|`` at a saved time gives the
            ``lyapunov_increase`` label.
        speed_tol: ``converged`` requires max(|v|, |w|, |u|) ≤ speed_tol (m/s) at t1.
        rate_tol: ``converged`` requires max(|q|, |p|, |r|) ≤ rate_tol (rad/s) at t1.
        angle_tol_frac: ``converged`` requires |φ|, |θ|, |ψ| ≤ angle_tol_frac × their bounds at
            t1 (in [0, 1)). Without an attitude tolerance the settled set would reach the angle
            barriers, where L is unbounded, and no certificate could bound L on it
            (:func:`lbcs_jax.certify.settled_level`).
        verify_atol, verify_rtol: with ``verify``, two runs "part" at the first saved time
            where their position errors differ by more than ``verify_atol + verify_rtol·|e|``
            (m).
        verify_L_rtol: with ``verify``, L is confirmed on its own while the two runs' L differ by at
            most ``lyap_atol + verify_L_rtol·|L|`` (``L_parted_at``); the certificates then widen L
            by that much (not only by ``lyap_*``). Default 1e-3: on the Table 1 ROA samples the two
            runs' L part within seconds at 1e-6, with the positions; 1e-3 keeps L confirmed much
            longer on many of them for a widening of L that is small against the certificates'
            margins (docs/certificates.md, docs/studies/roa.md).
        adjoint: key of :data:`ADJOINTS`; only matters when differentiating the solve.
        lateral: ``"full"`` (default): the closed loop as it is, everywhere. ``"mirror"`` (crossing
            solvers, ``barrier`` formulation only): inside the ball |e| ≤ ``mirror_radius`` of every
            vertical passage the lateral motion is replaced by the mirror law (:mod:`lbcs_jax.mirror`, docs/numerics.md
            section 2) — the way through the target crossings of the paper's gains, where the full
            lateral relay costs orders of magnitude more steps. The trajectory says where the model
            took over (``modelled_from``, ``n_modelled``); the lateral phase after it is modelled.
        mirror_radius: the ball's radius, m (default 0.1).
    """

    __slots__ = ()

    def __new__(cls, *args, **kwargs):
        fields = _SettingsFields(*args, **kwargs)
        if fields.solver is None and isinstance(fields.formulation, str) and fields.formulation in DEFAULT_SOLVER:
            fields = fields._replace(solver=DEFAULT_SOLVER[fields.formulation])
        self = super().__new__(cls, *fields)
        _check_settings(self)
        return self

    @classmethod
    def _make(cls, iterable):
        return cls(*iterable)

    def _replace(self, **changes):
        bad = set(changes) - set(self._fields)
        if bad:
            raise ValueError(f"unknown setting(s) {sorted(bad)}; valid: {self._fields}")
        if "formulation" in changes and "solver" not in changes and self.solver == DEFAULT_SOLVER.get(self.formulation):
            changes["solver"] = None  # a defaulted solver follows the formulation
        return type(self)(**{**self._asdict(), **changes})

    def __replace__(self, **changes):  # copy.replace (Python ≥ 3.13) checks like _replace
        return self._replace(**changes)


class Trajectory(NamedTuple):
    """Result of :func:`simulate`; every field is an array (batched under ``vmap``).

    Attributes:
        ts: saved times (n_save,), s. Entries after an early stop are NaN (see ``valid``).
        xs: saved states (n_save, 12), eq. (5) order; NaN after an early stop.
        ys: the same in the formulation's internal coordinates (n_save, 12) — for
            ``barrier``: (position error, angles, η); they carry more digits than ``xs``.
        L: L(x(t)) at the saved times (n_save,); NaN after an early stop or outside D(L).
        valid: which saved entries were reached (n_save,), bool.
        outcome: index into :data:`OUTCOMES`, int.
        event_time: time of the first failure (the stop of the integration for
            ``left_domain``/``nonfinite``/``max_steps``/``solver_failed``, the first
            saved time of excess rise for ``lyapunov_increase``); NaN if none.
        t_end: last time the integrator reached, s.
        x_end: state at ``t_end`` (12,).
        final_distance: |position − τ| at ``t_end``, m (from the internal state).
        max_L_rise: largest rise of L above its running minimum over the saved times.
        min_margin: smallest of S1..S3, D1..D6 over the saved times (> 0 inside D(L)).
        num_steps, num_accepted, num_rejected: solver statistics.
        solver_result: diffrax ``RESULTS`` index (0 = successful).
        parted_at: with ``verify``, the first saved time at which the two independent
            integrations differ by more than the tolerance (NaN: never, or not verified).
        verify_max_diff: with ``verify``, the largest position difference (m) up to the
            end of the shorter run (NaN if not verified).
        L_parted_at: with ``verify``, the first saved time at which the two runs' L differ by more
            than ``lyap_atol + verify_L_rtol·|L|``, or ``a`` saved a state ``b`` did not reach, or the
            mirror model took over (NaN: never, or not verified). L stays confirmed long after the
            positions part (scenario 2: 7 digits at 95 s), and the trap and band certificates read L
            alone (docs/certificates.md).
        modelled: the saved times inside a ball of the mirror model (n_save,), bool (all False without it).
        modelled_from: with ``lateral="mirror"``, the time the mirror model first replaced the
            lateral motion (entry into a ball), s: from there on the lateral phase is the model's, and
            ``ys`` holds the lateral state at rest inside each ball (L adds the part set aside). NaN:
            never.
        n_modelled: the number of ball passages the mirror model replaced (0 without it).
    """

    ts: jax.Array
    xs: jax.Array
    ys: jax.Array
    L: jax.Array
    valid: jax.Array
    outcome: jax.Array
    event_time: jax.Array
    t_end: jax.Array
    x_end: jax.Array
    final_distance: jax.Array
    max_L_rise: jax.Array
    min_margin: jax.Array
    num_steps: jax.Array
    num_accepted: jax.Array
    num_rejected: jax.Array
    solver_result: jax.Array
    parted_at: jax.Array
    verify_max_diff: jax.Array
    L_parted_at: jax.Array
    modelled: jax.Array
    modelled_from: jax.Array
    n_modelled: jax.Array

    @property
    def label(self):
        """Outcome as a string (or a numpy array of strings for a batch)."""
        o = np.asarray(self.outcome)
        if o.ndim == 0:
            return OUTCOMES[int(o)]
        return np.asarray(OUTCOMES, dtype=object)[o]

    def __repr__(self) -> str:
        # Short: label, horizon, steps and shape (a batch: its label counts), not 16 arrays.
        xs = f"xs {tuple(np.shape(self.xs))}"
        try:
            o = np.asarray(self.outcome)
            if o.ndim == 0:
                n = int(self.n_modelled)
                model = f", lateral modelled in {n} ball(s) from {float(self.modelled_from):g} s" if n else ""
                head = f"Trajectory({OUTCOMES[int(o)]}, t_end={float(self.t_end):g} s, {int(self.num_steps)} steps"
                return f"{head}{model}, {xs})"
            counts = np.bincount(o.ravel(), minlength=len(OUTCOMES))
            labels = ", ".join(f"{c} {k}" for k, c in zip(OUTCOMES, counts, strict=False) if c)
            n = o.shape[0] if o.ndim == 1 else o.shape
            return f"Trajectory(batch of {n}: {labels}; {xs})"
        except Exception:  # traced or placeholder fields (jit, tree_map): no values to show
            return f"Trajectory({xs})"

    def plot(self, params: Params, *, title: str = ""):
        """Overview figure (:func:`lbcs_jax.plotting.plot_trajectory`): path, position error, attitude,
        velocities and L(t) of an unbatched trajectory; ``params`` are the ones it was simulated with.

        Returns:
            A matplotlib ``Figure`` (``fig.savefig(path)``; in a notebook it shows itself)."""
        # Imported here, not at the top: plotting needs matplotlib, which a simulation does not.
        from .plotting import plot_trajectory

        if np.ndim(self.outcome) != 0:
            raise ValueError("plot() draws one trajectory; index a batch first, e.g. jax.tree.map(lambda a: a[0], tr)")
        return plot_trajectory(self, params, title=title)


def vector_field(t, y, args):
    """The closed loop's field in diffrax's form ``(t, y, args) -> ẏ`` with ``args = (params, form)``:
    the term of :func:`simulate_batchable`'s solve, and of the persistent lanes (:mod:`lbcs_jax.lanes`),
    which must integrate the same field."""
    params, form = args
    return form.vector_field(y, params)


def stop_condition(t, y, args, **kwargs):
    """diffrax's stop condition of a run: true outside D(L) or at a non-finite state, so the
    integration ends at the first accepted step there (shared with :mod:`lbcs_jax.lanes`)."""
    params, form = args
    return ~(jnp.all(jnp.isfinite(y)) & jnp.all(form.margins(y, params) > 0))


DEFAULT_SETTINGS = Settings()

SIMULATE_SETTINGS = Settings(
    formulation="barrier",
    solver="sundman_dp5",
    rtol=1e-8,
    atol=1e-10,
    max_steps=60_000_000,
    n_save=3001,
    lateral="mirror",
    verify_atol=1e-3,
)
"""The defaults of one run: :func:`simulate` without ``settings``, ``lbcs simulate`` and ``lbcs reproduce``.

Barrier coordinates with the crossing solver (:mod:`lbcs_jax.crossing`) and the mirror model inside
``mirror_radius`` of the target on vertical passages at the speed bound (docs/numerics.md, section 2):
the way through the paper's target crossings, where the full lateral relay needs orders of magnitude
more steps; the step cap is a budget for one run over the paper's 300 s. :class:`Settings`' own field
defaults (``lateral="full"``, 200 000 steps, 601 saved times) are a sweep's budget per sample.
``verify_atol`` is 1 mm: the claims of one run are decided at the metre scale (r_τ = 1 m), and a
partner that parts by less is no contradiction (docs/numerics.md, section 5). Overrides:
:func:`run_settings`."""


def run_settings(settings: Settings | None = None, **overrides) -> Settings:
    """The settings of one run: ``settings`` (default :data:`SIMULATE_SETTINGS`) with ``overrides``.

    With the defaults, overrides that name a solver or formulation the mirror model does not fit (a
    diffrax solver, coordinates other than ``barrier``) and no ``lateral`` integrate the lateral motion
    in full, as ``lbcs simulate --solver tsit5`` does; an explicit ``lateral="mirror"`` that does not fit
    is refused by :class:`Settings`.

    Raises:
        ValueError: an unknown setting, a value :class:`Settings` refuses, or ``settings`` that is not
            a :class:`Settings`.
    """
    bad = set(overrides) - set(Settings._fields)
    if bad:
        raise ValueError(f"unknown simulate setting(s) {sorted(bad)}; valid: {Settings._fields}")
    if settings is None:
        s = SIMULATE_SETTINGS._replace(lateral="full")._replace(**overrides)  # a Settings checks itself
        if "lateral" not in overrides and s.solver in CROSSING_SOLVERS and s.formulation == "barrier":
            s = s._replace(lateral=SIMULATE_SETTINGS.lateral)
        return s
    if not isinstance(settings, Settings):
        raise ValueError(f"settings must be an lbcs_jax.Settings, got {type(settings).__name__}")
    return settings._replace(**overrides)


STIFF_STEP_CONTROL = MappingProxyType({"pcoeff": 0.3, "icoeff": 0.4, "newton_rtol": 1e-5, "newton_atol": 1e-7})
"""Kvaerno5 step control measured on Table 1's δ3 = 1000 (stiff) workloads: a PI controller and
Newton tolerances looser than the step's — the implicit solvers' default (:func:`step_control`).
Against a tight reference it takes several times fewer steps than diffrax's defaults at the same
error (tests/test_simulate.py checks it; benchmarks/throughput.py, docs/performance.md)."""

EXPLICIT_STEP_CONTROL = MappingProxyType({"pcoeff": 0.0, "icoeff": 1.0})
"""The explicit diffrax solvers' default: diffrax's plain integral controller (a PI controller
barely changed benign Dopri8's steps, docs/performance.md)."""

IMPLICIT_SOLVERS = ("kvaerno3", "kvaerno5")


def step_control(settings: Settings) -> dict:
    """``pcoeff``, ``icoeff``, ``newton_rtol``, ``newton_atol`` of ``settings`` with each ``None``
    replaced by the solver's measured default (:data:`STIFF_STEP_CONTROL` for the implicit solvers,
    :data:`EXPLICIT_STEP_CONTROL` and no Newton iteration for the explicit ones)."""
    implicit = settings.solver in IMPLICIT_SOLVERS
    default = {
        **(STIFF_STEP_CONTROL if implicit else {**EXPLICIT_STEP_CONTROL, "newton_rtol": None, "newton_atol": None})
    }
    return {k: default[k] if getattr(settings, k) is None else getattr(settings, k) for k in default}


def make_solver(settings: Settings):
    """The diffrax solver of ``settings``; an implicit one with its Newton (chord) tolerances from
    :func:`step_control`, always explicit numbers (never diffrax's "take them from the controller"
    marker), so that the solver also works on diffrax's step API (:mod:`lbcs_jax.lanes`)."""
    cls = SOLVERS[settings.solver]
    if settings.solver not in IMPLICIT_SOLVERS:
        return cls()
    sc = step_control(settings)
    return cls(root_finder=diffrax.VeryChord(rtol=sc["newton_rtol"], atol=sc["newton_atol"]))


def make_controller(settings: Settings) -> diffrax.PIDController:
    """The step-size controller of ``settings``."""
    sc = step_control(settings)
    return diffrax.PIDController(rtol=settings.rtol, atol=settings.atol, pcoeff=sc["pcoeff"], icoeff=sc["icoeff"])


def simulate_batchable(x0: jax.Array, params: Params, t0, t1, settings: Settings = DEFAULT_SETTINGS) -> Trajectory:
    """Pure core of :func:`simulate`: no validation, safe under ``jit`` and ``vmap``.

    Args:
        x0: initial state (12,) inside D(L), natural coordinates.
        params: :class:`~lbcs_jax.Params` (unbatched inside a ``vmap``).
        t0, t1: start and end time, s (scalars; may be traced).
        settings: :class:`Settings` (static).

    Returns:
        :class:`Trajectory` (``parted_at`` and ``verify_max_diff`` are NaN: no verification).
    """
    s = settings
    form = FORMULATIONS[s.formulation]
    ts = jnp.linspace(t0, t1, s.n_save)
    if s.solver in CROSSING_SOLVERS:
        return _simulate_crossing(x0, params, ts, s, form)
    args = (params, form)
    solver = make_solver(s)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver,
        t0=t0,
        t1=t1,
        dt0=None,
        y0=form.to_internal(x0, params),
        args=args,
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=make_controller(s),
        event=diffrax.Event(stop_condition),
        max_steps=s.max_steps,
        adjoint=ADJOINTS[s.adjoint](),
        throw=False,
    )
    # Two sub-saves: the grid (unreached entries are filled with inf) and the stop state.
    (ts_grid, t_last), (ys_grid, y_last) = sol.ts, sol.ys
    st = sol.stats
    return label_solution(
        ts,
        ts_grid,
        ys_grid,
        t_last[0],
        y_last[0],
        result_code(sol.result),
        (st["num_steps"], st["num_accepted_steps"], st["num_rejected_steps"]),
        params,
        s,
    )


def _simulate_crossing(x0, params, ts, s: Settings, form) -> Trajectory:
    y0 = form.to_internal(x0, params)
    ts_saved, ys_saved, t_end, y_end, code, stats, mirrored = crossing.solve(
        y0,
        params,
        form,
        ts,
        **crossing_options(s),
        mirror_radius=s.mirror_radius if s.lateral == "mirror" else None,
    )
    return label_solution(
        ts, ts_saved, ys_saved, t_end, y_end, crossing_results(code), stats, params, s, mirrored=mirrored
    )


def crossing_options(s: Settings) -> dict:
    """The keywords of :func:`lbcs_jax.crossing.solve` that ``s`` sets (rtol, atol, max_steps, tableau), so
    that :mod:`lbcs_jax.crossing_lanes` runs exactly what ``simulate`` runs."""
    return dict(rtol=s.rtol, atol=s.atol, max_steps=s.max_steps, tableau=_CROSSING_TABLEAUS[s.solver])


def crossing_results(code):
    """diffrax ``RESULTS`` codes of :func:`lbcs_jax.crossing.solve`'s ``code`` (0 reached t1, 1 max_steps,
    2 left D(L) or non-finite), any shape."""
    return jnp.asarray((SUCCESSFUL, MAX_STEPS_REACHED, EVENT_OCCURRED))[code]


def label_solution(
    ts, ts_saved, ys_saved, t_end, y_end, result, stats, params: Params, settings: Settings, *, mirrored=None
) -> Trajectory:
    """Label one integration and compute its integrity checks (pure; shared by :func:`simulate_batchable`
    and the persistent-lane engine of :mod:`lbcs_jax.lanes`).

    Args:
        ts: the save grid (n_save,), s.
        ts_saved: the times the integrator saved (n_save,): ``ts`` where reached, ``inf`` after the stop.
        ys_saved: internal states at ``ts_saved`` (n_save, 12).
        t_end, y_end: where the integration stopped (scalar, (12,) internal).
        result: diffrax ``RESULTS`` code (int scalar): successful, max_steps_reached, event_occurred
            (the stop condition: outside D(L) or non-finite) or a solver failure.
        stats: (num_steps, num_accepted, num_rejected).
        params: :class:`~lbcs_jax.Params`; settings: :class:`Settings`.
        mirrored: ``None``, or the mirror model's record from :func:`lbcs_jax.crossing.solve`
            ``(aside (n_save,), inside (n_save,), passages)``: L adds the part set aside inside a ball;
            a ``converged`` or ``not_converged`` answer becomes ``unresolved`` where a passage broke the
            law's premise (asymmetric), and ``converged`` where the run ends inside a ball (its lateral
            state set aside).
    """
    s = settings
    form = FORMULATIONS[s.formulation]
    ts_grid, ys_grid = ts_saved, ys_saved
    valid = jnp.isfinite(ts_grid) & (ts_grid <= t_end)
    ys = jnp.where(valid[:, None], ys_grid, jnp.nan)
    xs = jax.vmap(form.from_internal, (0, None))(ys, params)
    x_end = form.from_internal(y_end, params)
    ts_out = jnp.where(valid, ts, jnp.nan)

    margins = jax.vmap(form.margins, (0, None))(ys, params)
    inside = jnp.all(margins > 0, axis=-1) & valid
    L = jax.vmap(form.lyapunov, (0, None))(ys, params)
    if mirrored is not None:
        L = L + mirrored[0]  # the lateral part set aside inside a ball
    L = jnp.where(inside, L, jnp.nan)
    min_margin = jnp.min(jnp.where(valid[:, None], margins, jnp.inf))

    # L must be non-increasing (eq. 29): compare with its running minimum.
    L_for_min = jnp.where(inside, L, jnp.inf)
    run_min = jax.lax.cummin(L_for_min)
    rise = jnp.where(inside, L - run_min, 0.0)
    excess = rise > s.lyap_atol + s.lyap_rtol * jnp.abs(run_min)
    max_rise = jnp.max(rise)
    first_excess = jnp.argmax(excess)
    any_excess = jnp.any(excess)

    event = result == EVENT_OCCURRED
    finite_end = jnp.all(jnp.isfinite(y_end)) & jnp.isfinite(t_end)
    left = ~jnp.all(form.margins(y_end, params) > 0) | jnp.any(valid & ~inside)
    e_end = form.position_error(y_end, params)
    dist = jnp.sqrt(jnp.sum(e_end * e_end))
    at_target = (
        (dist <= params.target.radius)
        & (jnp.max(jnp.abs(x_end[6:9])) <= s.speed_tol)
        & (jnp.max(jnp.abs(x_end[9:12])) <= s.rate_tol)
        & jnp.all(jnp.abs(x_end[3:6]) <= s.angle_tol_frac * params.limits.angle_max)
    )
    reached_t1 = result == SUCCESSFUL

    outcome = jnp.select(
        [
            ~finite_end,
            left,
            any_excess,  # a rise of L before a stall makes the reached part wrong too
            result == MAX_STEPS_REACHED,
            ~(reached_t1 | event),
            at_target,
        ],
        [NONFINITE, LEFT_DOMAIN, LYAPUNOV_INCREASE, MAX_STEPS, SOLVER_FAILED, CONVERGED],
        default=NOT_CONVERGED,
    )
    if mirrored is not None:
        passages = mirrored[2]
        doubt = passages.asymmetric | (passages.inside_end & (outcome == CONVERGED))
        outcome = jnp.where(doubt & ((outcome == CONVERGED) | (outcome == NOT_CONVERGED)), UNRESOLVED, outcome)
    outside_saved = valid & ~inside
    first_outside = first_saved_time(ts, outside_saved, jnp.inf)
    event_time = jnp.select(
        [outcome == LYAPUNOV_INCREASE, outcome == LEFT_DOMAIN, (outcome == CONVERGED) | (outcome == NOT_CONVERGED)],
        [ts[first_excess], jnp.minimum(first_outside, t_end), jnp.nan],
        default=t_end,
    )
    nan = jnp.full((), jnp.nan)
    return Trajectory(
        ts=ts_out,
        xs=xs,
        ys=ys,
        L=L,
        valid=valid,
        outcome=outcome.astype(jnp.int32),
        event_time=event_time,
        t_end=t_end,
        x_end=x_end,
        final_distance=dist,
        max_L_rise=max_rise,
        min_margin=min_margin,
        num_steps=stats[0],
        num_accepted=stats[1],
        num_rejected=stats[2],
        solver_result=result,
        parted_at=nan,
        verify_max_diff=nan,
        L_parted_at=nan,
        modelled=jnp.zeros(ts.shape, bool) if mirrored is None else mirrored[1] & valid,
        modelled_from=nan if mirrored is None else jnp.where(mirrored[2].count > 0, mirrored[2].first, jnp.nan),
        n_modelled=jnp.zeros((), jnp.int32) if mirrored is None else mirrored[2].count.astype(jnp.int32),
    )


def first_saved_time(ts, mask, never=jnp.nan) -> jax.Array:
    """The first of the saved times ``ts`` (n,) where ``mask`` (n,) holds, s; ``never`` if none. Pure."""
    return jnp.where(jnp.any(mask), ts[jnp.argmax(mask)], never)


def verification_partner(settings: Settings) -> Settings:
    """Default second integration for ``verify=True``, same formulation and grid.

    A diffrax solver gets the other family (implicit Kvaerno5 ↔ explicit Tsit5) at 10× tighter
    rtol and atol; Newton tolerances that were named are tightened 10× too, unnamed ones keep the
    measured default (:func:`step_control`). A crossing solver gets ``sundman_dp5`` at 10× tighter
    rtol and atol and twice ``max_steps`` (what 10× costs in the relay): for ``sundman_dp5`` itself
    that is a convergence check, not an independent method (the diffrax families stall at the
    crossing), chosen by measurement over ``sundman_dp8``, which is independent but converges more
    slowly in the lateral relay (docs/numerics.md, section 4). With
    ``lateral="mirror"`` the partner runs the same model and the positions are compared up to where the
    model first takes over (its lateral phase is *a* phase): it checks the integration up to the model,
    not the model (whose evidence is the mirror law's, docs/numerics.md sections 2 and 5)."""
    if settings.solver in CROSSING_SOLVERS:
        # 10× tighter costs ≈ 2× the steps in the relay (docs/numerics.md): a partner that runs out of
        # steps where the run does not confirms nothing after that
        tighter = dict(rtol=settings.rtol / 10, atol=settings.atol / 10, max_steps=2 * settings.max_steps)
        return settings._replace(solver="sundman_dp5", **tighter)
    other = "tsit5" if settings.solver in IMPLICIT_SOLVERS else "kvaerno5"
    tighter = {k: getattr(settings, k) / 10 for k in ("newton_rtol", "newton_atol") if getattr(settings, k) is not None}
    return settings._replace(solver=other, rtol=settings.rtol / 10, atol=settings.atol / 10, **tighter)


def _compared(a: Trajectory, b: Trajectory, params: Params, sa: Settings, sb: Settings):
    """Position errors of both runs (n_save, 3), where both are compared (n_save,), where ``a`` has a
    saved state that ``b`` does not confirm (n_save,), and where the mirror model took over (NaN: never).

    ``b`` confirms nothing where it stopped before ``a`` or where its model took over while ``a`` was
    still integrating (``b.modelled_from`` < ``a.modelled_from``, or ``a`` never modelled): there
    ``b``'s positions are a model's, not an integration's."""
    if sa.n_save != sb.n_save:
        raise ValueError("verification needs the same n_save for both runs")
    ea = jax.vmap(FORMULATIONS[sa.formulation].position_error, (0, None))(a.ys, params)
    eb = jax.vmap(FORMULATIONS[sb.formulation].position_error, (0, None))(b.ys, params)
    # the mirror model's lateral phase is *a* phase, different at each tolerance: compare up to it
    cut = jnp.fmin(a.modelled_from, b.modelled_from)
    before = jnp.isnan(cut) | (a.ts < cut)
    b_modelled = a.valid & (a.ts >= cut) & ~(a.ts >= a.modelled_from)  # NaN compares False: never modelled
    return ea, eb, a.valid & b.valid & before, (a.valid & ~b.valid & before) | b_modelled, cut


def verify_trajectories(a: Trajectory, b: Trajectory, params: Params, sa: Settings, sb: Settings) -> Trajectory:
    """Compare two integrations of the same problem on the same grid; return ``a`` with
    ``parted_at``, ``verify_max_diff``, ``L_parted_at`` set and the outcome ``unresolved`` where a
    ``converged``/``not_converged`` answer is not confirmed by ``b`` up to ``a.t_end`` (with the mirror
    model, positions are compared up to where either run's model took over, the labels still; where
    ``b``'s model took over first, ``a``'s positions from there are unconfirmed: a parting).

    Pure (jit/vmap-able); ``sa``, ``sb`` are the settings used for ``a`` and ``b``.
    """
    ea, eb, both, unconfirmed, cut = _compared(a, b, params, sa, sb)
    diff = jnp.where(both, jnp.linalg.norm(ea - eb, axis=-1), 0.0)
    tol = sa.verify_atol + sa.verify_rtol * jnp.linalg.norm(jnp.where(both[:, None], ea, 0.0), axis=-1)
    parted = both & ~(diff <= tol)  # a NaN is no agreement
    # Where b stopped before a, a's remainder is unconfirmed: that is a parting too.
    first = parted | unconfirmed
    parted_at = first_saved_time(a.ts, first)
    answered = (a.outcome == CONVERGED) | (a.outcome == NOT_CONVERGED)
    disagree = jnp.any(first) | (answered & (a.outcome != b.outcome))
    outcome = jnp.where(answered & disagree, UNRESOLVED, a.outcome).astype(jnp.int32)
    event_time = jnp.where(outcome == UNRESOLVED, jnp.where(jnp.isnan(parted_at), a.t_end, parted_at), a.event_time)
    return a._replace(
        outcome=outcome,
        event_time=event_time,
        parted_at=parted_at,
        verify_max_diff=jnp.max(diff),
        L_parted_at=_L_parted_at(a, b, both, unconfirmed, cut, sa),
    )


def _L_parted_at(a: Trajectory, b: Trajectory, both, unconfirmed, cut, sa: Settings) -> jax.Array:
    """The first saved time where ``a``'s L is not confirmed by ``b``'s to ``lyap_atol +
    verify_L_rtol·|L|`` (or ``b`` did not reach it, or a model took over at ``cut``), s; NaN: never."""
    slack = sa.lyap_atol + sa.verify_L_rtol * jnp.abs(a.L)
    first = (both & ~(jnp.abs(a.L - b.L) <= slack)) | unconfirmed  # a NaN is no agreement
    first = first | (a.valid & (a.ts >= cut))  # L after a model's take-over rests on the model
    return first_saved_time(a.ts, first)


def axis_parted_at(a: Trajectory, b: Trajectory, params: Params, sa: Settings, sb: Settings) -> jax.Array:
    """Per position axis, the first saved time from which two integrations no longer confirm that axis
    alone: |Δe_k| > ``verify_atol + verify_rtol·|e_k|``, ``a`` saved a state ``b`` did not reach, or the
    mirror model took over (positions are not compared after it), s; shape (3,), ``inf`` where the whole
    run is confirmed. After :func:`verify_trajectories`' ``parted_at`` (the whole position) one axis can
    stay confirmed: in scenario 2 the approach axis y for 30 s after x and z part at the crossing
    (docs/numerics.md, section 5). Pure (jit/vmap-able)."""
    ea, eb, both, unconfirmed, cut = _compared(a, b, params, sa, sb)
    tol = sa.verify_atol + sa.verify_rtol * jnp.abs(ea)
    first = (both[:, None] & ~(jnp.abs(ea - eb) <= tol)) | unconfirmed[:, None]  # a NaN is no agreement
    parted = jnp.where(jnp.any(first, axis=0), a.ts[jnp.argmax(first, axis=0)], jnp.inf)
    return jnp.minimum(parted, jnp.where(jnp.isnan(cut), jnp.inf, cut))


_simulate_jit = jax.jit(simulate_batchable, static_argnames=("settings",))
verify_jit = jax.jit(verify_trajectories, static_argnames=("sa", "sb"))
"""Compiled :func:`verify_trajectories` (``sa``, ``sb`` static): what :func:`simulate` and
:mod:`lbcs_jax.reproduce` compare two runs with, one compilation per pair of settings."""


def simulate(
    x0,
    params: Params,
    t1: float = 300.0,
    *,
    t0: float = 0.0,
    settings: Settings | None = None,
    verify: bool | Settings = False,
    **overrides,
) -> Trajectory:
    """Integrate the closed loop (31) from ``x0`` and label the outcome.

    Validates ``params`` and ``x0`` (outside ``jit``), then runs the compiled core; the
    compilation is cached per :class:`Settings`, so repeated calls with new states,
    parameters or horizons do not recompile.

    Args:
        x0: initial state (12,) strictly inside D(L), eq. (5) order, SI units.
        params: :class:`~lbcs_jax.Params`, e.g. ``scenario(1).params``.
        t1: final time, s.
        t0: initial time, s.
        settings: :class:`Settings`; default :data:`SIMULATE_SETTINGS` (``lbcs simulate``'s). Keyword
            ``overrides`` replace single fields (e.g. ``simulate(x0, p, rtol=1e-8, solver="tsit5")``;
            :func:`run_settings`).
        verify: ``True`` runs a second, independent integration
            (:func:`verification_partner`), or pass its :class:`Settings`; the result then
            carries ``parted_at``/``verify_max_diff``, and a ``converged`` or
            ``not_converged`` answer that the second run does not confirm becomes
            ``unresolved``.

    Returns:
        :class:`Trajectory`; ``traj.label`` is the outcome string.

    Raises:
        ValueError: invalid parameters, a batch of parameter sets, ``x0`` outside D(L),
            ``t1 <= t0``, unknown solver or setting.
        TypeError: a complex, non-numeric or float32 ``x0``.
    """
    require_x64()
    s = run_settings(settings, **overrides)
    validate_params(params)
    require_one_set(params, "simulate")
    x0 = validate_state(x0, params)
    if np.ndim(x0) != 1:
        raise ValueError(f"x0 must have shape (12,), got {np.shape(x0)}; use jax.vmap(simulate_batchable) for batches")
    if not (np.isfinite(float(t0)) and np.isfinite(float(t1))):
        raise ValueError(f"t0 and t1 must be finite times, got t0={t0}, t1={t1}")
    if not float(t1) > float(t0):
        raise ValueError(f"t1 must be > t0, got t0={t0}, t1={t1}")
    t0, t1 = as_f64(t0), as_f64(t1)
    traj = _simulate_jit(x0, params, t0, t1, settings=s)
    if verify is False:
        return traj
    sb = verification_partner(s) if verify is True else verify
    if not isinstance(sb, Settings):
        raise ValueError(f"verify must be True, False or an lbcs_jax.Settings, got {type(sb).__name__}")
    other = _simulate_jit(x0, params, t0, t1, settings=sb)
    return verify_jit(traj, other, params, sa=s, sb=sb)
