"""Wrong-answer tests for the layer users read: outcome labels, verification, claims verdicts,
sweep reductions, realizability numbers and tuning-loss terms (issue 20).

Every expectation here is computed independently of the code under test: from hand-built
arrays (no integrations), by hand formulas in numpy, or from the documented contract
(docs/guide.md "Outcome labels", docstrings). Each of the bugs planted for issue 20 fails at least
one test of this file (docs/testing.md lists which).
"""

import sys
from types import SimpleNamespace

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.realizability import realizability, summarize_realizability
from lbcs_jax.reproduce import NEAR_HORIZONTAL_RAD, PAPER_REACH_TIME, Run, evaluate_claims
from lbcs_jax.simulate import SOLVERS, axis_parted_at, label_solution, verification_partner, verify_trajectories
from lbcs_jax.sweep import roa_radius
from lbcs_jax.tune import trajectory_loss_terms

sim_mod = sys.modules["lbcs_jax.simulate"]
sweep_mod = sys.modules["lbcs_jax.sweep"]  # the package re-exports a function of the same name

CONVERGED, NOT_CONVERGED = lb.OUTCOMES.index("converged"), lb.OUTCOMES.index("not_converged")
MAX_STEPS, UNRESOLVED = lb.OUTCOMES.index("max_steps"), lb.OUTCOMES.index("unresolved")
# diffrax's own result codes, not the package's copies of them.
SUCCESSFUL = int(diffrax.RESULTS.successful._value)
MAX_STEPS_REACHED = int(diffrax.RESULTS.max_steps_reached._value)


@pytest.fixture(scope="module")
def p1():
    return lb.scenario(1).params  # τ = (0, 0, 85), r_τ = 1, vmax = 1, amax = (π/4, π/4, π/2)


def make_traj(params, ts, xs, *, valid=None, outcome=CONVERGED, formulation="barrier", L=None, t_end=None):
    """A Trajectory assembled by hand: ``xs`` natural states (n, 12); unreached rows are NaN."""
    ts, xs = np.asarray(ts, float), np.asarray(xs, float)
    n = len(ts)
    valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
    form = FORMULATIONS[formulation]
    ys = np.asarray(jax.vmap(form.to_internal, (0, None))(jnp.asarray(xs), params))
    ys = np.where(valid[:, None], ys, np.nan)
    xs = np.where(valid[:, None], xs, np.nan)
    if L is None:
        L = np.where(valid, np.asarray(jax.vmap(form.lyapunov, (0, None))(jnp.asarray(ys), params)), np.nan)
    last = int(np.nonzero(valid)[0][-1])
    nan = np.float64(np.nan)
    return lb.Trajectory(
        ts=np.where(valid, ts, np.nan),
        xs=xs,
        ys=ys,
        L=np.asarray(L, float),
        valid=valid,
        outcome=np.int32(outcome),
        event_time=nan,
        t_end=np.float64(ts[last] if t_end is None else t_end),
        x_end=xs[last],
        final_distance=np.float64(np.linalg.norm(xs[last, :3] - np.asarray(params.target.tau))),
        max_L_rise=np.float64(0.0),
        min_margin=np.float64(0.1),
        num_steps=np.int32(100),
        num_accepted=np.int32(100),
        num_rejected=np.int32(0),
        solver_result=np.int32(SUCCESSFUL),
        parted_at=nan,
        verify_max_diff=nan,
        L_parted_at=nan,
        modelled=np.zeros(n, bool),
        modelled_from=nan,
        n_modelled=np.int32(0),
    )


def state(params, e=(0.0, 0.0, 0.0), ang=(0.0, 0.0, 0.0), vel=(0.0,) * 6):
    """Natural state with position τ + e."""
    return np.concatenate([np.asarray(params.target.tau) + np.asarray(e, float), ang, vel])


# ---- 1. verification: the partner and the comparison ------------------------------------------


def _implicit(name):
    return issubclass(SOLVERS[name], diffrax.AbstractImplicitSolver)


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_default_partner_is_another_family_at_tighter_tolerances(solver):
    s = lb.Settings(solver=solver, rtol=1e-8, atol=1e-10, n_save=41, newton_rtol=1e-5)
    b = verification_partner(s)
    assert b != s, "verify=True would compare a run with itself"
    assert _implicit(b.solver) != _implicit(s.solver)
    assert b.rtol == pytest.approx(s.rtol / 10, rel=1e-12, abs=0) and b.atol == pytest.approx(
        s.atol / 10, rel=1e-12, abs=0
    )
    assert (b.formulation, b.n_save, b.max_steps) == (s.formulation, s.n_save, s.max_steps)
    assert (b.verify_atol, b.verify_rtol) == (s.verify_atol, s.verify_rtol)


def test_simulate_verify_true_integrates_the_partner(monkeypatch, sc1):
    # The integration is faked (it records its settings): simulate(verify=True) must run a
    # second integration with different settings, the default partner's.
    calls = []

    def fake(x0, params, t0, t1, settings):
        calls.append(settings)
        ts = np.linspace(0.0, float(t1), settings.n_save)
        return make_traj(params, ts, np.tile(state(params), (len(ts), 1)))

    monkeypatch.setattr(sim_mod, "_simulate_jit", fake)
    tr = lb.simulate(sc1.x0, sc1.params, 5.0, n_save=5, verify=True, solver="kvaerno5", settings=lb.Settings())
    assert len(calls) == 2 and calls[1] != calls[0]
    assert _implicit(calls[1].solver) != _implicit(calls[0].solver) and calls[1].rtol < calls[0].rtol
    assert tr.label == "converged" and float(tr.verify_max_diff) == 0.0
    # A crossing solver's partner is sundman_dp5 at 10x tighter tolerances (the diffrax families stall at
    # the crossing): for the default solver itself a convergence check, still a second integration.
    calls.clear()
    lb.simulate(sc1.x0, sc1.params, 5.0, n_save=5, verify=True, settings=lb.Settings())
    assert len(calls) == 2 and calls[0].solver == calls[1].solver == "sundman_dp5"
    assert calls[1].rtol == pytest.approx(calls[0].rtol / 10) and calls[1].atol == pytest.approx(calls[0].atol / 10)
    calls.clear()
    lb.simulate(sc1.x0, sc1.params, 5.0, n_save=5, verify=True, solver="sundman_dp8", settings=lb.Settings())
    assert (calls[0].solver, calls[1].solver) == ("sundman_dp8", "sundman_dp5")


def _pair(params, shift_from=None, shift=0.0, b_valid=None, b_outcome=CONVERGED, a_outcome=CONVERGED, e0=3.0):
    ts = np.linspace(0.0, 4.0, 5)
    xs = np.array([state(params, e=(e0 * (1 - k / 10), 0.0, 0.0)) for k in range(5)])  # |e| ≥ 0.6·e0
    xb = xs.copy()
    if shift_from is not None:
        xb[shift_from:, 1] += shift
    s = lb.Settings(n_save=5)
    a = make_traj(params, ts, xs, outcome=a_outcome)
    b = make_traj(params, ts, xb, outcome=b_outcome, valid=b_valid)
    return verify_trajectories(a, b, params, s, verification_partner(s)), ts


def test_verify_flags_a_pair_that_parts_at_the_first_excess(p1):
    # Runs apart by 1e-3 m from the 3rd saved time: tolerance 1e-6 + 1e-6·|e| ≈ 3e-6 m.
    tr, ts = _pair(p1, shift_from=2, shift=1e-3)
    assert lb.OUTCOMES[int(tr.outcome)] == "unresolved"
    assert float(tr.parted_at) == ts[2] and float(tr.event_time) == ts[2]
    assert float(tr.verify_max_diff) == pytest.approx(1e-3, rel=1e-9)


def test_verify_confirms_a_pair_within_the_relative_tolerance(p1):
    # |e| from 100 m down to 60 m: tolerance ≥ 6.1e-5 m, so 5e-5 m apart is confirmed; 2e-4 m > 1.01e-4 m is not.
    ok, _ = _pair(p1, shift_from=0, shift=5e-5, e0=100.0)
    assert lb.OUTCOMES[int(ok.outcome)] == "converged" and np.isnan(float(ok.parted_at))
    assert float(ok.verify_max_diff) == pytest.approx(5e-5, rel=1e-6)
    bad, ts = _pair(p1, shift_from=0, shift=2e-4, e0=100.0)
    assert lb.OUTCOMES[int(bad.outcome)] == "unresolved" and float(bad.parted_at) == ts[0]


def test_verify_flags_a_partner_that_stops_early_or_disagrees(p1):
    early, ts = _pair(p1, b_valid=[True, True, True, False, False])
    assert lb.OUTCOMES[int(early.outcome)] == "unresolved" and float(early.parted_at) == ts[3]
    other, _ = _pair(p1, b_outcome=NOT_CONVERGED)  # same positions, other label
    assert lb.OUTCOMES[int(other.outcome)] == "unresolved" and np.isnan(float(other.parted_at))
    assert float(other.event_time) == 4.0  # a.t_end when there is no parting time
    # Only converged/not_converged answers are overridden; a failure label stands.
    failed, ts = _pair(p1, shift_from=1, shift=1.0, a_outcome=MAX_STEPS)
    assert lb.OUTCOMES[int(failed.outcome)] == "max_steps" and float(failed.parted_at) == ts[1]


def _modelled_pair(params, a_from, b_from):
    """Identical runs on ts = 0..4 whose mirror models take over at ``a_from`` / ``b_from`` (NaN: never)."""
    ts = np.linspace(0.0, 4.0, 5)
    xs = np.array([state(params, e=(3.0 * (1 - k / 10), 0.0, 0.0)) for k in range(5)])
    s = lb.Settings(n_save=5)
    a = make_traj(params, ts, xs)._replace(modelled_from=np.float64(a_from))
    b = make_traj(params, ts, xs)._replace(modelled_from=np.float64(b_from))
    return verify_trajectories(a, b, params, s, verification_partner(s)), axis_parted_at(a, b, params, s, s)


def test_verify_confirms_nothing_where_only_the_partner_is_modelled(p1):
    """Where the partner's mirror model took over and ``a`` still integrates, the partner's positions are
    the model's: ``a``'s from there are unconfirmed (a parting), not trusted up to ``a.modelled_from``."""
    tr, axes = _modelled_pair(p1, a_from=3.5, b_from=1.5)
    assert float(tr.parted_at) == 2.0 and tr.label == "unresolved"  # a integrated t = 2, 3; b modelled them
    assert list(np.asarray(axes)) == [1.5, 1.5, 1.5]
    assert float(tr.L_parted_at) == 2.0  # L after a model's take-over rests on the model
    never, _ = _modelled_pair(p1, a_from=np.nan, b_from=2.5)  # a never modelled: unconfirmed to its end
    assert float(never.parted_at) == 3.0 and never.label == "unresolved"
    # the same start, or a's model first: positions compared up to it, nothing unconfirmed
    for a_from, b_from in ((2.5, 2.5), (1.5, 3.5), (np.nan, np.nan)):
        same, _ = _modelled_pair(p1, a_from, b_from)
        assert np.isnan(float(same.parted_at)) and same.label == "converged", (a_from, b_from)


def _L_pair(params, La, Lb, b_valid=None, shift=1e-3):
    """Positions apart by ``shift`` m from the 2nd saved time; L given by hand for both runs."""
    ts = np.linspace(0.0, 4.0, 5)
    xs = np.array([state(params, e=(3.0 * (1 - k / 10), 0.0, 0.0)) for k in range(5)])
    xb = xs.copy()
    xb[1:, 1] += shift
    s = lb.Settings(n_save=5)
    a = make_traj(params, ts, xs, L=La)
    b = make_traj(params, ts, xb, L=Lb, valid=b_valid)
    return verify_trajectories(a, b, params, s, verification_partner(s)), ts, s


def test_verify_confirms_L_on_its_own(p1):
    """L_parted_at: the first saved time where the two runs' L differ by more than lyap_atol +
    verify_L_rtol·|L|, independent of the positions' parting; a NaN L and a partner that stopped are
    partings too."""
    La = np.array([500.0, 400.0, 300.0, 200.0, 100.0])
    tr, ts, s = _L_pair(p1, La, La * (1 + 0.9 * lb.Settings().verify_L_rtol))  # within the tolerance everywhere
    assert float(tr.parted_at) == ts[1] and np.isnan(float(tr.L_parted_at))
    slack = s.lyap_atol + s.verify_L_rtol * La[3]
    Lb = La.copy()
    Lb[3] += 1.01 * slack  # just past the slack at the 4th saved time
    tr, ts, _ = _L_pair(p1, La, Lb)
    assert float(tr.L_parted_at) == ts[3]
    Lb[3] = La[3] + 0.99 * slack
    assert np.isnan(float(_L_pair(p1, La, Lb)[0].L_parted_at))
    Lb[2] = np.nan
    assert float(_L_pair(p1, La, Lb)[0].L_parted_at) == ts[2]
    stopped, ts, _ = _L_pair(p1, La, La, b_valid=[True, True, False, False, False])
    assert float(stopped.L_parted_at) == ts[2]
    same, _, _ = _L_pair(p1, La, La, shift=0.0)  # nothing parts: both NaN
    assert np.isnan(float(same.parted_at)) and np.isnan(float(same.L_parted_at))


# ---- 2. labels: converged needs distance, speed and rate --------------------------------------


def label(params, x_end, settings=None, saved=None, result=SUCCESSFUL, t1=10.0):
    """label_solution on a hand-made run in natural coordinates: every saved state is ``x_end``
    unless ``saved`` (n, 12) is given; the run reached t1 with diffrax code ``result``."""
    s = settings or lb.Settings(formulation="natural", n_save=3)
    x_end = jnp.asarray(x_end, jnp.float64)
    ys = jnp.tile(x_end, (s.n_save, 1)) if saved is None else jnp.asarray(saved, jnp.float64)
    ts = jnp.linspace(0.0, t1, s.n_save)
    tr = label_solution(ts, ts, ys, jnp.float64(t1), x_end, jnp.int32(result), (10, 10, 0), params, s)
    return tr.label


def test_at_the_target_and_at_rest_is_converged(p1):
    assert label(p1, state(p1, e=(0.3, -0.2, 0.4), vel=(0.01, -0.01, 0.02, 0.01, -0.02, 0.01))) == "converged"


@pytest.mark.parametrize("k", range(6), ids=["v", "w", "u", "q", "p", "r"])
def test_inside_the_sphere_but_moving_is_not_converged(p1, k):
    # One speed (k < 3) or one rate (k ≥ 3) just above its tolerance, all else at rest.
    tol = lb.Settings().speed_tol if k < 3 else lb.Settings().rate_tol
    vel = np.zeros(6)
    vel[k] = -2 * tol
    assert label(p1, state(p1, e=(0.1, 0.0, 0.0), vel=vel)) == "not_converged"
    vel[k] = -tol  # exactly at the tolerance: "≤" is converged
    assert label(p1, state(p1, e=(0.1, 0.0, 0.0), vel=vel)) == "converged"
    vel[k] = -np.nextafter(tol, 1.0)  # one ulp past it
    assert label(p1, state(p1, e=(0.1, 0.0, 0.0), vel=vel)) == "not_converged"


def test_speed_and_rate_tolerances_come_from_settings(p1):
    x = state(p1, vel=(0.1, 0.0, 0.0, 0.0, 0.0, 0.3))
    base = lb.Settings(formulation="natural", n_save=3)
    assert label(p1, x, base) == "not_converged"
    assert label(p1, x, base._replace(speed_tol=0.2)) == "not_converged"  # the rate still too high
    assert label(p1, x, base._replace(rate_tol=0.4)) == "not_converged"  # the speed still too high
    assert label(p1, x, base._replace(speed_tol=0.2, rate_tol=0.4)) == "converged"


def test_distance_threshold_is_the_target_radius(p1):
    # τ1 = 0, so the x offset is exact.
    assert label(p1, state(p1, e=(1.0, 0.0, 0.0))) == "converged"  # |e| = r_τ exactly
    assert label(p1, state(p1, e=(np.nextafter(1.0, 2.0), 0.0, 0.0))) == "not_converged"
    assert label(p1, state(p1, e=(0.8, 0.8, 0.0))) == "not_converged"  # |e| = 1.13 m
    p_big = lb.make_params(radius=2.0)
    assert label(p_big, state(p_big, e=(0.8, 0.8, 0.0))) == "converged"


def test_failure_labels_and_their_precedence(p1):
    x_ok = state(p1)
    amax = float(p1.limits.angle_max[0])
    # An angle at its bound at the end: left_domain, even though the run reached t1 at rest.
    assert label(p1, state(p1, ang=(amax, 0.0, 0.0))) == "left_domain"
    assert label(p1, np.where(np.arange(12) == 0, np.nan, x_ok)) == "nonfinite"
    assert label(p1, x_ok, result=MAX_STEPS_REACHED) == "max_steps"
    assert label(p1, x_ok, result=int(diffrax.RESULTS.singular._value)) == "solver_failed"
    # L rising between saved times (closer, then farther away): lyapunov_increase outranks max_steps.
    saved = np.stack([state(p1, e=(3.0, 0, 0)), state(p1, e=(1.0, 0, 0)), state(p1, e=(2.0, 0, 0))])
    L = [float(lb.paper.lyapunov(jnp.asarray(x), p1)) for x in saved]
    assert L[2] > L[1] * (1 + 1e-3)  # the premise
    assert label(p1, x_ok, saved=saved) == "lyapunov_increase"
    assert label(p1, x_ok, saved=saved, result=MAX_STEPS_REACHED) == "lyapunov_increase"


# ---- 3. realizability: the delivered lateral force uses the clipped thrust ---------------------


def _b3(phi, theta, psi):
    """Body z-axis in the earth frame: third column of Rz(ψ)·Ry(θ)·Rx(φ), built by matrix product."""
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return (Rz @ Ry @ Rx)[:, 2]


def _force(params, x, acc):
    m, g = float(params.physical.m), float(params.physical.g)
    kap = np.asarray(params.physical.kappa)[:3]
    return m * (np.asarray(acc[:3]) + [0.0, 0.0, g]) + kap * np.asarray(x[6:9])


def _metrics(params, x, acc):
    return realizability(jnp.asarray(x), jnp.asarray(acc, jnp.float64), jnp.full(6, 1.0), params)


def test_lateral_delivered_uses_the_clipped_thrust_when_over_the_limit(p1):
    ang = (0.2, -0.3, 0.4)
    x = state(p1, ang=ang, vel=(0.3, -0.2, 0.1, 0.0, 0.0, 0.0))
    acc = np.array([3.0, -2.0, 15.0, 0.0, 0.0, 0.0])
    f, b3, tmax = _force(p1, x, acc), _b3(*ang), float(p1.physical.thrust_max)
    assert f @ b3 > 1.1 * tmax  # the premise: the projection is over the limit
    expected = tmax * (b3[:2] @ f[:2]) / (f[:2] @ f[:2])
    r = _metrics(p1, x, acc)
    np.testing.assert_allclose(float(r.lateral_delivered), expected, rtol=1e-12)
    assert bool(r.over_thrust) and float(r.force) == pytest.approx(np.linalg.norm(f), rel=1e-14)
    assert float(r.tilt) == pytest.approx(np.arccos(b3[2]), rel=1e-12)
    assert float(r.required_tilt) == pytest.approx(np.arctan2(np.linalg.norm(f[:2]), f[2]), rel=1e-12)


@pytest.mark.parametrize("F_over_tmax, expected", [(0.5, 1.0), (1.6, 1 / 1.6), (4.0, 0.25)])
def test_a_thrust_aligned_with_the_force_delivers_min_1_tmax_over_f(p1, F_over_tmax, expected):
    # b3 = (sin θ, 0, cos θ) and the force along it: one thrust delivers it all, up to thrust_max.
    theta = 0.3
    m, g, tmax = float(p1.physical.m), float(p1.physical.g), float(p1.physical.thrust_max)
    F = F_over_tmax * tmax
    x = state(p1, ang=(0.0, theta, 0.0))
    acc = np.array([F * np.sin(theta) / m, 0.0, F * np.cos(theta) / m - g, 0.0, 0.0, 0.0])
    r = _metrics(p1, x, acc)
    np.testing.assert_allclose(float(r.lateral_delivered), expected, rtol=1e-12)
    assert bool(r.over_thrust) == (F_over_tmax > 1)
    s = summarize_realizability(x[None], acc[None], np.ones((1, 6)), p1)
    assert s["median_lateral_delivered"] == pytest.approx(expected, rel=1e-12)
    assert s["fraction_over_thrust"] == float(F_over_tmax > 1)


def test_a_downward_command_gives_zero_thrust_and_no_lateral_force(p1):
    ang = (0.1, 0.2, 0.0)
    x = state(p1, ang=ang)
    acc = np.array([2.0, 1.0, -30.0, 0.0, 0.0, 0.0])  # force points down: the projection is < 0
    assert _force(p1, x, acc) @ _b3(*ang) < 0
    assert float(_metrics(p1, x, acc).lateral_delivered) == 0.0


def test_lateral_delivered_is_nan_without_a_horizontal_command(p1):
    x = state(p1, vel=(0.5, 0.5, 0.5, 0, 0, 0))  # drag 0.005 N < 1 % of the weight (0.196 N)
    assert np.isnan(float(_metrics(p1, x, np.zeros(6)).lateral_delivered))


# ---- claims verdicts on made-up runs -------------------------------------------------------


def make_run(n, ts, xs, outcome=CONVERGED, L=None, acc=None, U_ok=None, t1=None):
    sc = lb.scenario(n, t1=float(ts[-1] if t1 is None else t1))
    p = sc.params
    ts, xs = np.asarray(ts, float), np.asarray(xs, float)
    if L is None:
        L = np.linspace(10.0, 1.0, len(ts))
    tr = make_traj(p, ts, xs, outcome=outcome, L=L, formulation="natural")
    vmax = np.asarray(p.limits.vel_max)
    return Run(
        scenario=sc,
        traj=tr,
        wall_s=0.0,
        ts=ts,
        xs=xs,
        dist=np.linalg.norm(xs[:, :3] - np.asarray(p.target.tau), axis=1),
        vel_margin=1 - np.abs(xs[:, 6:12]) / vmax,
        acc=np.zeros((len(ts), 6)) if acc is None else np.asarray(acc, float),
        U=np.ones((len(ts), 6)),
        U_ok=np.ones((len(ts), 6), bool) if U_ok is None else np.asarray(U_ok, bool),
    )


# The rows measured on the run (rows decided by certificates alone, without the run, are not
# tested here).
RUN_KEYS = (
    "lyapunov_nonincreasing",
    "reaches_target",
    "reach_time",
    "hovering",
    "near_horizontal",
    "constraints_respected",
    "inputs_bounded",
    "physical_realizability",
)


def verdicts(n, run):
    v = {r["key"]: r["verdict"] for r in evaluate_claims(n, run)}
    assert set(RUN_KEYS) <= set(v)
    return {k: v[k] for k in RUN_KEYS}


def _approach(p, dists, ang=(0.0, 0.0, 0.0), vel=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0)):
    return np.array([state(p, e=(d, 0.0, 0.0), ang=ang, vel=vel) for d in dists])


def test_claims_on_a_run_that_arrives_and_stays(p1):
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    run = make_run(1, ts, _approach(p1, [80.0, 50.0, 20.0, 0.5, 0.2]))
    v = verdicts(1, run)
    assert v["reaches_target"] == "reproduced" and v["hovering"] == "reproduced"
    assert v["reach_time"] == "reproduced"  # 90 s, the paper's t_τ
    assert v["near_horizontal"] == "reproduced" and v["constraints_respected"] == "reproduced"
    assert v["lyapunov_nonincreasing"] == "reproduced" and v["inputs_bounded"] == "reproduced"
    assert v["physical_realizability"] == "reproduced"  # hover command: one thrust does it
    rows = {r["key"]: r for r in evaluate_claims(1, run)}
    assert rows["reach_time"]["measured"]["t_reach_s"] == 90.0


def test_claims_on_a_run_that_arrives_late_leaves_or_never_arrives(p1):
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    late = verdicts(1, make_run(1, ts, _approach(p1, [80.0, 50.0, 20.0, 5.0, 0.5])))
    assert late["reach_time"] == "not reproduced"  # 120 s against 90 s ± 10 %
    assert late["hovering"] == "reproduced"
    left = verdicts(1, make_run(1, ts, _approach(p1, [80.0, 50.0, 0.5, 0.9, 1.5]), outcome=NOT_CONVERGED))
    assert left["reaches_target"] == "reproduced" and left["hovering"] == "contradicted"
    # A 60 s horizon ends before the arrival window (90 s ± 10 %): nothing is decided.
    short = make_run(1, ts[:3], _approach(p1, [80.0, 60.0, 40.0]), outcome=NOT_CONVERGED)
    never = verdicts(1, short)
    assert never["reaches_target"] == "unresolved" and never["hovering"] == "unresolved"
    assert never["reach_time"] == "unresolved"


def test_reach_time_is_not_reproduced_when_a_finished_run_is_still_away_past_the_window(p1):
    # Found by this file as a strict xfail; fixed in reproduce.evaluate_claims_unchecked.
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    run = make_run(1, ts, _approach(p1, [80.0, 60.0, 40.0, 20.0, 5.0]), outcome=NOT_CONVERGED)
    assert verdicts(1, run)["reach_time"] == "not reproduced"


def test_scenario2_reach_time_is_forbidden_by_the_velocity_bounds():
    # τ − x0 = (50, 90, 85) m at ≤ 1 m/s per axis: no arrival before 89 s, the paper says 70 s.
    p2 = lb.scenario(2).params
    ts = np.array([0.0, 35.0, 70.0])
    run = make_run(2, ts, _approach(p2, [90.0, 40.0, 0.5]))
    assert PAPER_REACH_TIME[2] == 70.0 and verdicts(2, run)["reach_time"] == "contradicted"


def test_near_horizontal_threshold_on_roll_and_pitch_only(p1):
    ts = np.array([0.0, 1.0, 2.0])
    th = NEAR_HORIZONTAL_RAD
    for ang, want in [
        ((th, -th, 1.0), "reproduced"),  # at the threshold; yaw does not count
        ((0.0, -np.nextafter(th, 1.0), 0.0), "contradicted"),
        ((1.5 * th, 0.0, 0.0), "contradicted"),
    ]:
        xs = _approach(p1, [3.0, 2.0, 0.5])
        xs[1, 3:6] = ang
        assert verdicts(1, make_run(1, ts, xs))["near_horizontal"] == want, ang


def test_constraints_respected_needs_every_margin_positive(p1):
    ts = np.array([0.0, 1.0, 2.0])
    xs = _approach(p1, [3.0, 2.0, 0.5], vel=(0.999, -0.999, 0.5, 0.9, -0.9, 0.0))
    assert verdicts(1, make_run(1, ts, xs))["constraints_respected"] == "reproduced"
    at_bound = xs.copy()
    at_bound[1, 7] = -1.0  # |w| = vmax
    assert verdicts(1, make_run(1, ts, at_bound))["constraints_respected"] == "contradicted"
    ang_bound = xs.copy()
    ang_bound[2, 5] = -float(p1.limits.angle_max[2])  # |ψ| = ψmax
    assert verdicts(1, make_run(1, ts, ang_bound))["constraints_respected"] == "contradicted"


def test_lyapunov_and_inputs_verdicts(p1):
    ts = np.array([0.0, 1.0, 2.0, 3.0])
    xs = _approach(p1, [3.0, 2.0, 1.5, 0.5])
    rising = verdicts(1, make_run(1, ts, xs, L=[4.0, 3.0, 3.1, 2.0]))
    assert rising["lyapunov_nonincreasing"] == "contradicted"
    U_ok = np.ones((4, 6), bool)
    U_ok[0, 0] = False  # U1x undefined once
    assert verdicts(1, make_run(1, ts, xs, U_ok=U_ok))["inputs_bounded"] == "contradicted"


def test_physical_realizability_verdict(p1):
    ts = np.array([0.0, 1.0, 2.0])
    xs = _approach(p1, [3.0, 2.0, 0.5])  # level attitude
    lateral = np.tile([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], (3, 1))  # 2 N sideways: level b3 delivers 0 %
    assert verdicts(1, make_run(1, ts, xs, acc=lateral))["physical_realizability"] == "contradicted"
    heavy = np.tile([0.0, 0.0, 15.0, 0.0, 0.0, 0.0], (3, 1))  # 49.6 N > thrust_max = 39.2 N
    assert verdicts(1, make_run(1, ts, xs, acc=heavy))["physical_realizability"] == "contradicted"
    # Tilted along the command at 1.6 × thrust_max on one state of three: 62.5 % delivered, 1/3 over.
    m, g, tmax, th = 2.0, 9.8, 39.2, 0.3
    tilted = xs.copy()
    tilted[:, 4] = th
    F = np.array([0.5, 0.5, 1.6]) * tmax
    acc = np.stack([F * np.sin(th) / m, 0 * F, F * np.cos(th) / m - g] + [0 * F] * 3, axis=1)
    tilted[:, 6:12] = 0.0
    rows = {r["key"]: r for r in evaluate_claims(1, make_run(1, ts, tilted, acc=acc))}
    assert rows["physical_realizability"]["verdict"] == "reproduced"
    assert rows["physical_realizability"]["measured"]["median_lateral_delivered"] == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("bad", ["lyapunov_increase", "left_domain", "nonfinite", "solver_failed", "unresolved"])
def test_an_untrustworthy_run_has_no_verdict(p1, bad):
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    run = make_run(1, ts, _approach(p1, [80.0, 50.0, 20.0, 0.5, 0.2]), outcome=lb.OUTCOMES.index(bad))
    assert set(verdicts(1, run).values()) == {"unresolved"}


def test_a_max_steps_run_keeps_its_verdicts_but_not_hovering(p1):
    ts = np.array([0.0, 30.0, 60.0, 90.0])
    xs = _approach(p1, [80.0, 50.0, 20.0, 0.5])
    xs[1, 3] = 0.2  # tilted en route
    # L stays far above any level that would certify hovering without the rest of the run.
    v = verdicts(1, make_run(1, ts, xs, outcome=MAX_STEPS, t1=300.0, L=[1e12, 1e11, 1e10, 1e9]))
    assert v["hovering"] == "unresolved"  # the integration stopped before t1
    assert v["near_horizontal"] == "contradicted" and v["reaches_target"] == "reproduced"


# ---- sweep reductions -------------------------------------------------------------------------


def test_reduce_metrics_on_a_hand_made_trajectory(p1):
    s = lb.Settings(n_save=10)
    ts = np.linspace(0.0, 9.0, 10)
    valid = np.arange(10) < 8
    xs = np.array(
        [
            state(p1, e=(5.0 - 0.6 * k, 0.0, 0.0), ang=(0.1 * k, -0.05 * k, 0.2), vel=(0.9 - 0.1 * k, 0, 0, 0, 0, 0.3))
            for k in range(10)
        ]
    )
    xs[3, 4] = -0.6  # the largest |θ|
    xs[8:, 3:] = 0.7  # unreached rows: must not count (make_traj stores NaN there, as label_solution does)
    L = np.array([10, 8, 9, 7, 7 + 1e-8, 6.5, 6.5 + 1e-4, 6, 100.0, 100.0])
    tr = make_traj(p1, ts, xs, valid=valid, L=L)
    r = sweep_mod.trajectory_row(tr, p1, s)
    amax, vmax = np.asarray(p1.limits.angle_max), np.asarray(p1.limits.vel_max)
    xv = xs[valid]
    np.testing.assert_allclose(r.max_angle_frac, np.max(np.abs(xv[:, 3:6]), 0) / amax, rtol=1e-14)
    np.testing.assert_allclose(r.max_angle_frac[1], 0.6 / amax[1], rtol=1e-14)
    np.testing.assert_allclose(r.max_vel_frac, np.max(np.abs(xv[:, 6:12]), 0) / vmax, rtol=1e-12)
    np.testing.assert_allclose(r.min_S, np.min(0.5 * (amax**2 - xv[:, 3:6] ** 2), 0), rtol=1e-12)
    np.testing.assert_allclose(r.min_D, np.min(0.5 * (vmax**2 - xv[:, 6:12] ** 2), 0), rtol=1e-10)
    # Rises above the running minimum beyond 1e-9 + 1e-6·|min|: 8 → 9 and 6.5 → 6.5001 (not 7 → 7 + 1e-8).
    assert int(r.n_L_increases) == 2
    assert int(sweep_mod.trajectory_row(tr, p1, s._replace(lyap_rtol=1e-3)).n_L_increases) == 1
    assert float(r.L0) == 10.0 and float(r.LT) == 6.0
    # |e| = 5 − 0.6k ≤ 1 first at k = 7 (0.8 m).
    assert float(r.reach_time) == ts[7]


def test_reduce_reach_time_is_nan_when_never_inside(p1):
    ts = np.linspace(0.0, 3.0, 4)
    tr = make_traj(p1, ts, np.array([state(p1, e=(3.0 - 0.5 * k, 0, 0)) for k in range(4)]))
    assert np.isnan(float(sweep_mod.trajectory_row(tr, p1, lb.Settings(n_save=4)).reach_time))


def test_roa_radius_brackets_a_known_boundary(monkeypatch, p1):
    # Fake sweep: ray 0 is attracted up to 3.3 m, ray 1 everywhere, ray 2 never resolved.
    R = np.array([3.3, np.inf, -1.0])
    seen = []

    def fake_sweep(x0, params, t1, settings=None, **kw):
        r = np.linalg.norm(np.asarray(x0)[:, :2] - np.asarray(params.target.tau)[:2], axis=1)
        seen.append(r)
        o = np.where(r <= R, CONVERGED, NOT_CONVERGED)
        return SimpleNamespace(outcome=np.where(R < 0, MAX_STEPS, o))

    monkeypatch.setattr(sweep_mod, "sweep", fake_sweep)
    dirs = np.array([[1.0, 0.0], [0.0, 2.0], [-1.0, -1.0]])
    out = roa_radius(state(p1), p1, ("x", "y"), dirs, r_max=10.0, t1=1.0, n_bisect=8)
    lo, hi = out["low"], out["high"]
    assert lo[0] <= 3.3 < hi[0] and hi[0] - lo[0] == pytest.approx(10.0 / 2**8, rel=1e-12)
    assert lo[1] == 10.0 and hi[1] == np.inf
    assert lo[2] == 0.0 and hi[2] == pytest.approx(10.0 / 2**8, rel=1e-12)
    np.testing.assert_array_equal(out["n_unresolved"], [0, 0, 9])
    np.testing.assert_allclose(np.linalg.norm(out["directions"], axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(seen[0], 10.0, rtol=1e-12)  # the first evaluation is at r_max on every ray


# ---- tuning-loss terms against independent quadrature ----------------------------------------


def _trapz(y, dx):
    y = np.asarray(y, float)
    return dx * (np.sum(y) - 0.5 * (y[0] + y[-1]))


def _soft_max(b, beta):
    z = beta * np.asarray(b, float).ravel()
    return (z.max() + np.log(np.mean(np.exp(z - z.max())))) / beta


def _loss_case(p, valid=None):
    T, n = 8.0, 9
    ts = np.linspace(0.0, T, n)
    k = np.arange(n)
    xs = np.array(
        [
            state(
                p,
                e=(4.0 - 0.4 * i, 1.0 - 0.1 * i, -2.0 + 0.2 * i),
                ang=(0.1 * np.sin(i), -0.05 * i, 0.3),
                vel=(0.6, -0.2 * np.cos(i), 0.1, 0.05 * i, -0.3, 0.02),
            )
            for i in k
        ]
    )
    s = lb.Settings(n_save=n)
    return T, ts, xs, s, make_traj(p, ts, xs, valid=valid)


@pytest.mark.parametrize("beta", [0.5, 10.0])
def test_loss_terms_against_independent_quadrature(p1, beta):
    T, ts, xs, s, tr = _loss_case(p1)
    dt = ts[1] - ts[0]
    ref = xs + 0.01 * np.arange(12)[None, :]
    terms = np.asarray(trajectory_loss_terms(tr, p1, T, s, sharpness=beta, ref_xs=jnp.asarray(ref)))
    e = xs[:, :3] - np.asarray(p1.target.tau)
    amax, vmax = np.asarray(p1.limits.angle_max), np.asarray(p1.limits.vel_max)
    frac = np.concatenate([xs[:, 3:6] / amax, xs[:, 6:12] / vmax], axis=1)
    b = -np.log1p(-(frac**2))  # −log(S/S_max), −log(D/D_max)
    acc = np.array([np.asarray(lb.paper.closed_loop(jnp.asarray(x), p1))[6:12] for x in xs])  # natural coordinates
    want = [
        _trapz(np.sum(e * e, 1), dt) / T,
        _trapz(xs[:, 3] ** 2 + xs[:, 4] ** 2, dt) / T,
        _soft_max(b, beta),
        _trapz(np.sum(acc * acc, 1), dt) / T,
        _trapz(np.sum((xs[:, :6] - ref[:, :6]) ** 2, 1), dt) / T,
    ]
    np.testing.assert_allclose(terms, want, rtol=1e-9)
    assert b.mean() < terms[2] < b.max()


def test_margin_term_limits_and_masking(p1):
    T, ts, xs, s, tr = _loss_case(p1)
    amax, vmax = np.asarray(p1.limits.angle_max), np.asarray(p1.limits.vel_max)
    b = -np.log1p(-(np.concatenate([xs[:, 3:6] / amax, xs[:, 6:12] / vmax], axis=1) ** 2))
    sharp = float(trajectory_loss_terms(tr, p1, T, s, sharpness=1e4)[2])
    assert b.max() - np.log(b.size) / 1e4 - 1e-12 <= sharp <= b.max() + 1e-12
    # At rest and level: every barrier is 0, so is the term (and so is the effort at the target).
    rest = make_traj(p1, ts, np.tile(state(p1), (len(ts), 1)))
    t_rest = np.asarray(trajectory_loss_terms(rest, p1, T, s))
    assert t_rest[2] == pytest.approx(0.0, abs=1e-15) and t_rest[3] == pytest.approx(0.0, abs=1e-20)
    # An early stop: the unreached saved times add nothing to the soft maximum's mean.
    valid = np.arange(len(ts)) < 5
    _, _, _, _, cut = _loss_case(p1, valid=valid)
    got = trajectory_loss_terms(cut, p1, T, s, sharpness=0.5)
    np.testing.assert_allclose(float(got[2]), _soft_max(b[valid], 0.5), rtol=1e-9)
    # The integrals run over the cells whose both ends were reached: no half cell past the stop.
    e2 = np.sum((xs[valid, :3] - np.asarray(p1.target.tau)) ** 2, 1)
    np.testing.assert_allclose(float(got[0]), _trapz(e2, ts[1] - ts[0]) / T, rtol=1e-12)


def test_effort_of_a_constant_state_is_its_squared_acceleration(p1):
    T, ts, _, s, _ = _loss_case(p1)
    x = state(p1, e=(2.0, -1.0, 0.5), ang=(0.1, 0.05, 0.0), vel=(0.2, 0.1, -0.3, 0.0, 0.1, 0.0))
    tr = make_traj(p1, ts, np.tile(x, (len(ts), 1)))
    acc = np.asarray(lb.paper.closed_loop(jnp.asarray(x), p1))[6:12]
    got = np.asarray(trajectory_loss_terms(tr, p1, T, s))
    np.testing.assert_allclose(got[3], np.sum(acc**2), rtol=1e-10)
    np.testing.assert_allclose(got[0], 2.0**2 + 1.0 + 0.25, rtol=1e-12)
    np.testing.assert_allclose(got[1], 0.1**2 + 0.05**2, rtol=1e-12)


def test_barrier_and_natural_trajectories_give_the_same_terms(p1):
    T, ts, xs, _, tr_b = _loss_case(p1)
    s_n = lb.Settings(formulation="natural", n_save=len(ts))
    tr_n = make_traj(p1, ts, xs, formulation="natural")
    a = np.asarray(trajectory_loss_terms(tr_b, p1, T, lb.Settings(n_save=len(ts))))
    np.testing.assert_allclose(np.asarray(trajectory_loss_terms(tr_n, p1, T, s_n)), a, rtol=1e-9)
