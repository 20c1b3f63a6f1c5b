"""How one start is integrated: one interface (:class:`Integrator`), one implementation per family of
integrators, and one registry (:data:`INTEGRATORS`) from a solver name to its integrator.

An integrator turns an initial state, parameters, a save grid and :class:`~lbcs_jax.Settings` into a
labelled :class:`~lbcs_jax.Trajectory` (:meth:`Integrator.solve`, pure: jit- and vmap-able), says which
settings it accepts (:meth:`Integrator.check`) and names its verification partner
(:meth:`Integrator.partner`). Two families:

- :class:`DiffraxIntegrator`: diffrax's ``diffeqsolve`` with a Runge–Kutta solver (explicit Tsit5,
  Dopri5, Dopri8 or implicit Kvaerno3, Kvaerno5), a PID step-size controller and the stop condition
  "outside D(L) or non-finite" as an event;
- :class:`CrossingIntegrator`: :func:`lbcs_jax.crossing.solve`, an embedded Runge–Kutta pair in a
  Sundman time that integrates through the target crossing, with the mirror model
  (:mod:`lbcs_jax.mirror`) as its ``lateral="mirror"`` option.

Callers never branch on a solver name: :func:`integrator_of` gives the integrator of a ``Settings``,
and what differs between families is a method or an attribute of it. How many starts run at once
(vmapped groups, persistent lanes) is :mod:`lbcs_jax.engines`' concern.
"""

import abc
from types import MappingProxyType

import diffrax
import jax.numpy as jnp

from . import crossing
from .formulation import FORMULATIONS
from .outcomes import EVENT_OCCURRED, MAX_STEPS_REACHED, SUCCESSFUL, result_code
from .params import Params
from .trajectory import Trajectory, label_solution

ADJOINTS = MappingProxyType(
    {
        "recursive": diffrax.RecursiveCheckpointAdjoint,
        "forward": diffrax.ForwardMode,
    }
)
"""Names accepted by ``Settings.adjoint``: how derivatives through the solve are taken.
``recursive`` (diffrax's default: reverse mode with recursive checkpointing; for
``jax.grad``) or ``forward`` (forward mode; for ``jax.jvp``/``jax.jacfwd`` — cheaper when
few parameters are differentiated, see :mod:`lbcs_jax.tune`). Forward values are identical."""

STIFF_STEP_CONTROL = MappingProxyType({"pcoeff": 0.3, "icoeff": 0.4, "newton_rtol": 1e-5, "newton_atol": 1e-7})
"""Kvaerno5 step control measured on Table 1's δ3 = 1000 (stiff) workloads: a PI controller and
Newton tolerances looser than the step's — the implicit solvers' default (:func:`step_control`).
Against a tight reference it takes several times fewer steps than diffrax's defaults at the same
error (tests/test_simulate.py checks it; benchmarks/throughput.py, docs/performance.md)."""

EXPLICIT_STEP_CONTROL = MappingProxyType({"pcoeff": 0.0, "icoeff": 1.0})
"""The explicit diffrax solvers' default: diffrax's plain integral controller (a PI controller
barely changed benign Dopri8's steps, docs/performance.md)."""


def vector_field(t, y, args):
    """The closed loop's field in diffrax's form ``(t, y, args) -> ẏ`` with ``args = (params, form)``:
    the term of :class:`DiffraxIntegrator`'s solve, and of the persistent lanes (:mod:`lbcs_jax.lanes`),
    which must integrate the same field."""
    params, form = args
    return form.vector_field(y, params)


def stop_condition(t, y, args, **kwargs):
    """diffrax's stop condition of a run: true outside D(L) or at a non-finite state, so the
    integration ends at the first accepted step there (shared with :mod:`lbcs_jax.lanes`)."""
    params, form = args
    return ~(jnp.all(jnp.isfinite(y)) & jnp.all(form.margins(y, params) > 0))


class Integrator(abc.ABC):
    """One family of integrators of the closed loop (31), for one start.

    Attributes:
        implicit: whether the method is implicit (a Newton iteration per step).
        lateral_modes: the values of ``Settings.lateral`` it integrates (``"full"``; ``"mirror"``: the
            mirror model inside the target crossings).
        reverse_differentiable: whether ``jax.grad`` goes through :meth:`solve` (else forward mode only).
    """

    implicit: bool = False
    lateral_modes: tuple = ("full",)
    reverse_differentiable: bool = False

    @abc.abstractmethod
    def solve(self, x0, params: Params, t0, t1, settings) -> Trajectory:
        """Integrate from ``x0`` (12,) (natural coordinates, inside D(L)) from ``t0`` to ``t1``, s (scalars,
        may be traced), save on ``settings.n_save`` equally spaced times and label the run (pure;
        ``settings`` static)."""

    @abc.abstractmethod
    def partner(self, settings):
        """The default verification partner of ``settings``: a second integration of the same problem on
        the same grid, independent or at least tighter (:func:`lbcs_jax.simulate.verification_partner`)."""

    def check(self, settings) -> None:
        """Refuse ``settings`` this integrator cannot run (``ValueError``, one line); the generic fields are
        checked by :class:`~lbcs_jax.Settings` itself. Default: every lateral mode of
        :attr:`lateral_modes` in every formulation."""
        return None

    def step_control(self, settings) -> dict:
        """``pcoeff``, ``icoeff``, ``newton_rtol``, ``newton_atol`` of ``settings`` with each ``None`` replaced
        by this method's measured default: :data:`STIFF_STEP_CONTROL` for implicit methods,
        :data:`EXPLICIT_STEP_CONTROL` and no Newton iteration for explicit ones."""
        default = (
            STIFF_STEP_CONTROL if self.implicit else {**EXPLICIT_STEP_CONTROL, "newton_rtol": None, "newton_atol": None}
        )
        return {k: default[k] if getattr(settings, k) is None else getattr(settings, k) for k in default}


class DiffraxIntegrator(Integrator):
    """diffrax's ``diffeqsolve`` with the solver class ``solver_cls`` (reverse-differentiable with
    ``Settings.adjoint="recursive"``, forward with ``"forward"``)."""

    reverse_differentiable = True

    def __init__(self, solver_cls, *, implicit: bool):
        self.solver_cls = solver_cls
        self.implicit = implicit

    def __repr__(self) -> str:
        return f"DiffraxIntegrator({self.solver_cls.__name__})"

    def make_solver(self, settings):
        """The diffrax solver of ``settings``; an implicit one with its Newton (chord) tolerances from
        :meth:`step_control`, always explicit numbers (never diffrax's "take them from the controller"
        marker), so that the solver also works on diffrax's step API (:mod:`lbcs_jax.lanes`)."""
        if not self.implicit:
            return self.solver_cls()
        sc = self.step_control(settings)
        return self.solver_cls(root_finder=diffrax.VeryChord(rtol=sc["newton_rtol"], atol=sc["newton_atol"]))

    def make_controller(self, settings) -> diffrax.PIDController:
        """The step-size controller of ``settings`` (:func:`make_controller`)."""
        return make_controller(settings)

    def solve(self, x0, params: Params, t0, t1, settings) -> Trajectory:
        s = settings
        form = FORMULATIONS[s.formulation]
        ts = jnp.linspace(t0, t1, s.n_save)
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vector_field),
            self.make_solver(s),
            t0=t0,
            t1=t1,
            dt0=None,
            y0=form.to_internal(x0, params),
            args=(params, form),
            saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
            stepsize_controller=self.make_controller(s),
            event=diffrax.Event(stop_condition),
            max_steps=s.max_steps,
            adjoint=ADJOINTS[s.adjoint](),
            throw=False,
        )
        # Two sub-saves: the grid (unreached entries are filled with inf) and the stop state.
        (ts_grid, t_last), (ys_grid, y_last) = sol.ts, sol.ys
        st = sol.stats
        stats = (st["num_steps"], st["num_accepted_steps"], st["num_rejected_steps"])
        return label_solution(ts, ts_grid, ys_grid, t_last[0], y_last[0], result_code(sol.result), stats, params, s)

    def partner(self, settings):
        """The other family (implicit Kvaerno5 ↔ explicit Tsit5) at 10× tighter rtol and atol; Newton
        tolerances that were named are tightened 10× too, unnamed ones keep the measured default."""
        other = "tsit5" if self.implicit else "kvaerno5"
        named = ("newton_rtol", "newton_atol")
        tighter = {k: getattr(settings, k) / 10 for k in named if getattr(settings, k) is not None}
        return settings._replace(solver=other, rtol=settings.rtol / 10, atol=settings.atol / 10, **tighter)


class CrossingIntegrator(Integrator):
    """:func:`lbcs_jax.crossing.solve` with the embedded pair ``tableau`` (error coordinates only; the mirror
    model inside ``mirror_radius`` of the target with ``lateral="mirror"``, barrier coordinates only).
    Forward only: its loop is a ``lax.while_loop``."""

    lateral_modes = ("full", "mirror")

    def __init__(self, tableau, *, name: str):
        self.tableau = tableau
        self.name = name

    def __repr__(self) -> str:
        return f"CrossingIntegrator({self.name})"

    def check(self, settings) -> None:
        s = settings
        if s.formulation == "natural":
            raise ValueError(
                f"solver {s.solver!r} needs error coordinates: formulation 'barrier' or 'physical' "
                "(with 'natural', name a diffrax solver, e.g. solver='kvaerno5')"
            )
        if s.lateral == "mirror" and s.formulation != "barrier":
            raise ValueError(
                f"lateral='mirror' is the paper's closed loop's (formulation 'barrier'), got {s.formulation!r}: the "
                "mirror law is not derived for the physical single-thrust model"
            )

    def options(self, settings) -> dict:
        """The keywords of :func:`lbcs_jax.crossing.solve` that ``settings`` set (rtol, atol, max_steps,
        tableau), so that :mod:`lbcs_jax.crossing_lanes` runs exactly what :meth:`solve` runs."""
        s = settings
        return dict(rtol=s.rtol, atol=s.atol, max_steps=s.max_steps, tableau=self.tableau)

    def solve(self, x0, params: Params, t0, t1, settings) -> Trajectory:
        s = settings
        form = FORMULATIONS[s.formulation]
        ts = jnp.linspace(t0, t1, s.n_save)
        y0 = form.to_internal(x0, params)
        ts_saved, ys_saved, t_end, y_end, code, stats, mirrored = crossing.solve(
            y0,
            params,
            form,
            ts,
            **self.options(s),
            mirror_radius=s.mirror_radius if s.lateral == "mirror" else None,
        )
        result = crossing_results(code)
        return label_solution(ts, ts_saved, ys_saved, t_end, y_end, result, stats, params, s, mirrored=mirrored)

    def partner(self, settings):
        """``sundman_dp5`` at 10× tighter rtol and atol and twice ``max_steps``: 10× tighter costs ≈ 2× the
        steps in the relay (docs/numerics.md), and a partner that runs out of steps where the run does
        not confirms nothing after that."""
        tighter = dict(rtol=settings.rtol / 10, atol=settings.atol / 10, max_steps=2 * settings.max_steps)
        return settings._replace(solver="sundman_dp5", **tighter)


def crossing_results(code):
    """diffrax ``RESULTS`` codes of :func:`lbcs_jax.crossing.solve`'s ``code`` (0 reached t1, 1 max_steps,
    2 left D(L) or non-finite), any shape."""
    return jnp.asarray((SUCCESSFUL, MAX_STEPS_REACHED, EVENT_OCCURRED))[code]


SOLVERS = MappingProxyType(
    {
        "kvaerno5": diffrax.Kvaerno5,
        "kvaerno3": diffrax.Kvaerno3,
        "tsit5": diffrax.Tsit5,
        "dopri5": diffrax.Dopri5,
        "dopri8": diffrax.Dopri8,
    }
)
"""diffrax solvers accepted by ``Settings(solver=...)``, implicit (Kvaerno) or explicit."""

IMPLICIT_SOLVERS = ("kvaerno3", "kvaerno5")
"""The implicit ones among :data:`SOLVERS`."""

INTEGRATORS = MappingProxyType(
    {name: DiffraxIntegrator(cls, implicit=name in IMPLICIT_SOLVERS) for name, cls in sorted(SOLVERS.items())}
    | {f"sundman_{k}": CrossingIntegrator(t, name=f"sundman_{k}") for k, t in crossing.TABLEAUS.items()}
)
"""Every solver name accepted by ``Settings(solver=...)`` and its :class:`Integrator`: the one place a
name becomes a method."""

SOLVER_NAMES = tuple(INTEGRATORS)
"""Every name accepted by ``Settings(solver=...)``: the diffrax solvers (sorted), then the crossing
solvers."""

CROSSING_SOLVERS = tuple(n for n, i in INTEGRATORS.items() if isinstance(i, CrossingIntegrator))
"""Solvers of :mod:`lbcs_jax.crossing` (not diffrax): Dormand–Prince 5(4) or Prince–Dormand 8(7) in a
Sundman time with errors measured against the distance to the target — the ones that integrate through
the target crossing. Barrier-type formulations only; a sweep runs them in persistent lanes
(:mod:`lbcs_jax.crossing_lanes`; with the mirror model vmapped, in groups of ``lanes``); not
reverse-differentiable."""


def integrator_of(settings) -> Integrator:
    """The :class:`Integrator` of ``settings.solver`` (a name of :data:`SOLVER_NAMES`)."""
    return INTEGRATORS[settings.solver]


def step_control(settings) -> dict:
    """:meth:`Integrator.step_control` of ``settings``' integrator: the step control it runs with."""
    return integrator_of(settings).step_control(settings)


def make_solver(settings):
    """The diffrax solver of ``settings`` (a diffrax solver name): :meth:`DiffraxIntegrator.make_solver`."""
    return diffrax_integrator(settings).make_solver(settings)


def make_controller(settings) -> diffrax.PIDController:
    """The diffrax step-size controller of ``settings``' tolerances and step control (:func:`step_control`),
    whatever their solver (the crossing solver has its own step control, which does not read it)."""
    sc = step_control(settings)
    return diffrax.PIDController(rtol=settings.rtol, atol=settings.atol, pcoeff=sc["pcoeff"], icoeff=sc["icoeff"])


def diffrax_integrator(settings) -> DiffraxIntegrator:
    """The :class:`DiffraxIntegrator` of ``settings``; ``ValueError`` for another family."""
    i = integrator_of(settings)
    if not isinstance(i, DiffraxIntegrator):
        raise ValueError(f"solver {settings.solver!r} is not a diffrax solver ({', '.join(sorted(SOLVERS))})")
    return i
