"""Closed-loop simulation with an honest outcome label per trajectory.

:func:`simulate` integrates eq. (31) (sign-corrected, :func:`~lbcs_jax.paper.closed_loop`) and
checks the result against what the paper's theory guarantees: the state stays in D(L)
and L does not increase (eq. 29). Every way a trajectory can fail comes back as a label
(:data:`OUTCOMES`), never as an exception that kills a batch and never as a silent NaN.
The integration is the :class:`~lbcs_jax.integrators.Integrator` of the settings' solver
(:func:`~lbcs_jax.integrators.integrator_of`); the labels are :func:`~lbcs_jax.trajectory.label_solution`'s.
The core (:func:`simulate_batchable`) is pure, so it can be ``jit``-ed and ``vmap``-ed
over initial states and per-sample parameters.
"""

from types import MappingProxyType
from typing import NamedTuple

import jax
import numpy as np

from ._precision import as_f64, require_x64
from .formulation import FORMULATIONS
from .integrators import ADJOINTS, INTEGRATORS, SOLVER_NAMES, integrator_of
from .integrators import CROSSING_SOLVERS as CROSSING_SOLVERS

# re-exported: the integrators' names simulate has always offered
from .integrators import EXPLICIT_STEP_CONTROL as EXPLICIT_STEP_CONTROL
from .integrators import IMPLICIT_SOLVERS as IMPLICIT_SOLVERS
from .integrators import SOLVERS as SOLVERS
from .integrators import STIFF_STEP_CONTROL as STIFF_STEP_CONTROL
from .integrators import crossing_results as crossing_results
from .integrators import make_controller as make_controller
from .integrators import make_solver as make_solver
from .integrators import step_control as step_control
from .integrators import stop_condition as stop_condition
from .integrators import vector_field as vector_field
from .mirror import DEFAULT_RADIUS

# re-exported: simulate's labels (lb.OUTCOMES, lbcs_jax.simulate.CONVERGED)
from .outcomes import CONVERGED as CONVERGED
from .outcomes import EVENT_OCCURRED as EVENT_OCCURRED
from .outcomes import LEFT_DOMAIN as LEFT_DOMAIN
from .outcomes import LYAPUNOV_INCREASE as LYAPUNOV_INCREASE
from .outcomes import MAX_STEPS as MAX_STEPS
from .outcomes import MAX_STEPS_REACHED as MAX_STEPS_REACHED
from .outcomes import NONFINITE as NONFINITE
from .outcomes import NOT_CONVERGED as NOT_CONVERGED
from .outcomes import OUTCOMES as OUTCOMES
from .outcomes import SOLVER_FAILED as SOLVER_FAILED
from .outcomes import SUCCESSFUL as SUCCESSFUL
from .outcomes import UNRESOLVED as UNRESOLVED
from .outcomes import result_code as result_code
from .params import Params, require_one_set, validate_params, validate_state
from .trajectory import Trajectory, verify_jit

# re-exported: a trajectory's labels and checks, as simulate has always offered them
from .trajectory import axis_parted_at as axis_parted_at
from .trajectory import first_saved_time as first_saved_time
from .trajectory import label_solution as label_solution
from .trajectory import verify_trajectories as verify_trajectories

LATERAL_MODES = ("full", "mirror")
"""Values of ``Settings.lateral``: the full lateral motion, or the mirror model inside the crossings."""


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float | np.floating)


def _check_settings(s) -> None:
    """The checks a :class:`Settings` runs on itself when it is built; what only one integrator
    refuses, its :meth:`~lbcs_jax.integrators.Integrator.check` says."""
    if not isinstance(s.formulation, str) or s.formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {sorted(FORMULATIONS)}, got {s.formulation!r}")
    if not isinstance(s.solver, str) or s.solver not in SOLVER_NAMES:
        raise ValueError(f"solver must be one of {list(SOLVER_NAMES)}, got {s.solver!r}")
    if not isinstance(s.lateral, str) or s.lateral not in LATERAL_MODES:
        raise ValueError(f"lateral must be one of {list(LATERAL_MODES)}, got {s.lateral!r}")
    integrator = integrator_of(s)
    if s.lateral not in integrator.lateral_modes:
        able = ", ".join(n for n, i in INTEGRATORS.items() if s.lateral in i.lateral_modes)
        raise ValueError(f"lateral={s.lateral!r} needs a crossing solver ({able}), got {s.solver!r}")
    integrator.check(s)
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


def lateral_fits(settings: Settings, lateral: str) -> bool:
    """Whether ``settings`` with ``lateral`` in place of theirs are valid :class:`Settings`: the lateral
    mode is one of their integrator's and fits their formulation (``"mirror"``: a crossing solver in
    barrier coordinates). The one rule :func:`run_settings` and the CLI choose a default mode by."""
    try:
        settings._replace(lateral=lateral)
    except ValueError:
        return False
    return True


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
        if "lateral" not in overrides and lateral_fits(s, SIMULATE_SETTINGS.lateral):
            s = s._replace(lateral=SIMULATE_SETTINGS.lateral)
        return s
    if not isinstance(settings, Settings):
        raise ValueError(f"settings must be an lbcs_jax.Settings, got {type(settings).__name__}")
    return settings._replace(**overrides)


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
    return integrator_of(settings).solve(x0, params, t0, t1, settings)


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
    return integrator_of(settings).partner(settings)


_simulate_jit = jax.jit(simulate_batchable, static_argnames=("settings",))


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
