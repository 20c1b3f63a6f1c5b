"""One test per claim function of :mod:`lbcs_jax.claims`, each fed a hand-made run.

Every expected verdict follows from the claim's definition (its docstring); the runs are built
with the helpers of tests/test_wrong_answers.py. Scenario 1: τ = (0, 0, 85), r_τ = 1 m,
vmax = 1, amax = (π/4, π/4, π/2), t_τ = 90 s in the paper; scenario 2: x0 = 0, τ = (50, 90, 85).
"""

import numpy as np
import pytest
from test_wrong_answers import MAX_STEPS, NOT_CONVERGED, RUN_KEYS, _approach, make_run, make_traj, state

import lbcs_jax as lb
from lbcs_jax.certify import trap_level
from lbcs_jax.claims import (
    NEAR_HORIZONTAL_RAD,
    REACH_TIME_RTOL,
    RUN_CLAIMS,
    claim_constraints_respected,
    claim_hovering,
    claim_inputs_bounded,
    claim_lyapunov_nonincreasing,
    claim_near_horizontal,
    claim_physical_realizability,
    claim_reach_time,
    claim_reaches_target,
    evaluate_claims,
    evaluate_claims_unchecked,
)
from lbcs_jax.robustness_claim import PAPER_REACH_TIME
from lbcs_jax.simulate import axis_parted_at, verify_trajectories

R_TAU = 1.0
TS3 = np.array([0.0, 1.0, 2.0])
TS5 = np.array([0.0, 30.0, 60.0, 90.0, 120.0])


@pytest.fixture(scope="module")
def p1():
    return lb.scenario(1).params


def verdict(claim, run, n=1, finished=True, r_tau=R_TAU):
    return claim(n, run, finished=finished, span="over the test span", r_tau=r_tau)["verdict"]


def test_the_registry_gives_one_row_per_claim_in_table_order(p1):
    run = make_run(1, TS3, _approach(p1, [3.0, 2.0, 0.5]))
    rows = evaluate_claims_unchecked(1, run, True, "over the test span", R_TAU)
    assert [r["key"] for r in rows] == list(RUN_KEYS) and len(RUN_CLAIMS) == len(RUN_KEYS)
    assert all(set(r) == {"key", "claim", "where", "measured", "verdict", "evidence"} for r in rows)


def test_lyapunov_nonincreasing(p1):
    xs = _approach(p1, [3.0, 2.0, 1.5, 0.5])
    ts = np.arange(4.0)
    assert verdict(claim_lyapunov_nonincreasing, make_run(1, ts, xs, L=[4.0, 3.0, 3.0, 2.0])) == "reproduced"
    # a rise of 0.1 above the running minimum, 5 % of min L = 2: far above lyap_rtol
    assert verdict(claim_lyapunov_nonincreasing, make_run(1, ts, xs, L=[4.0, 3.0, 3.1, 2.0])) == "contradicted"
    # the solver's own label counts even when the saved L does not show the rise
    flagged = make_run(1, ts, xs, L=[4.0, 3.0, 2.5, 2.0], outcome=lb.OUTCOMES.index("lyapunov_increase"))
    assert verdict(claim_lyapunov_nonincreasing, flagged) == "contradicted"


def test_reaches_target(p1):
    arrives = make_run(1, TS3, _approach(p1, [3.0, 1.0, 0.5]))  # |x − τ| = r_τ exactly counts as inside
    row = claim_reaches_target(1, arrives, finished=True, span="", r_tau=R_TAU)
    assert row["verdict"] == "reproduced" and row["measured"]["t_first_inside_s"] == 1.0
    assert row["measured"]["min_distance_m"] == 0.5
    never = make_run(1, TS3, _approach(p1, [3.0, 2.0, 1.5]))
    assert verdict(claim_reaches_target, never) == "unresolved"
    assert verdict(claim_reaches_target, never, r_tau=1.5) == "reproduced"


@pytest.mark.parametrize(
    ("dists", "want"),
    [
        ([80.0, 50.0, 20.0, 0.5, 0.2], "reproduced"),  # arrives at 90 s, the paper's t_τ
        ([80.0, 50.0, 0.5, 0.5, 0.2], "not reproduced"),  # 60 s: earlier than 90 s − 10 %
        ([80.0, 50.0, 20.0, 5.0, 0.5], "not reproduced"),  # 120 s: later than 90 s + 10 %
        ([80.0, 60.0, 40.0, 20.0, 5.0], "not reproduced"),  # never, over a run past 99 s
    ],
)
def test_reach_time_scenario1(p1, dists, want):
    assert PAPER_REACH_TIME[1] == 90.0 and REACH_TIME_RTOL == 0.1
    assert verdict(claim_reach_time, make_run(1, TS5, _approach(p1, dists))) == want


def test_reach_time_unresolved_when_the_run_ends_inside_the_window(p1):
    # never inside, and the reached part ends at 90 s < 99 s: a later arrival would still count
    run = make_run(1, TS5[:4], _approach(p1, [80.0, 60.0, 40.0, 20.0]), outcome=NOT_CONVERGED)
    assert verdict(claim_reach_time, run) == "unresolved"


def test_reach_time_scenario2_is_forbidden_by_the_velocity_bounds():
    sc = lb.scenario(2)
    p2 = sc.params
    # each axis needs |τ_i − x0_i| − r_τ at ≤ vmax_i: (90 − 1)/1 = 89 s > the paper's 70 s
    bound = np.max(
        (np.abs(np.asarray(p2.target.tau) - np.asarray(sc.x0[:3])) - R_TAU) / np.asarray(p2.limits.vel_max[:3])
    )
    run = make_run(2, np.array([0.0, 35.0, 70.0]), _approach(p2, [90.0, 40.0, 0.5]))  # arrives at 70 s anyway
    row = claim_reach_time(2, run, finished=True, span="", r_tau=R_TAU)
    assert bound == 89.0 and row["measured"]["t_min_allowed_by_bounds_s"] == 89.0
    assert row["verdict"] == "contradicted"


def test_hovering_of_a_finished_run(p1):
    stays = make_run(1, TS5, _approach(p1, [80.0, 50.0, 20.0, 0.5, 0.2]))
    assert verdict(claim_hovering, stays) == "reproduced"
    leaves = make_run(1, TS5, _approach(p1, [80.0, 50.0, 0.5, 0.9, 1.5]))
    assert verdict(claim_hovering, leaves) == "contradicted"
    never = make_run(1, TS5, _approach(p1, [80.0, 60.0, 40.0, 20.0, 5.0]))
    assert verdict(claim_hovering, never) == "unresolved"


def test_hovering_of_a_run_that_stopped_early(p1):
    ts = TS5[:4]
    trap = float(trap_level(p1.target.radius, p1))
    inside = _approach(p1, [80.0, 50.0, 0.5, 0.3])

    def stopped(xs, L):
        return make_run(1, ts, xs, outcome=MAX_STEPS, t1=300.0, L=L)

    # inside since the arrival, and L at the last saved time at or below the trap level
    assert verdict(claim_hovering, stopped(inside, [8 * trap, 4 * trap, 2 * trap, 0.5 * trap]), finished=False) == (
        "reproduced"
    )
    # inside since the arrival, but L still above the trap level: the rest of the run could leave
    assert verdict(claim_hovering, stopped(inside, [8 * trap, 4 * trap, 3 * trap, 2 * trap]), finished=False) == (
        "unresolved"
    )
    # the reached part already leaves r_τ after the arrival, whatever L says
    leaves = _approach(p1, [80.0, 0.5, 20.0, 0.5])
    assert verdict(claim_hovering, stopped(leaves, [4.0, 3.0, 2.0, 1e-9]), finished=False) == "contradicted"
    never = _approach(p1, [80.0, 60.0, 40.0, 20.0])
    assert verdict(claim_hovering, stopped(never, [4.0, 3.0, 2.0, 1e-9]), finished=False) == "unresolved"


def test_near_horizontal(p1):
    xs = _approach(p1, [3.0, 2.0, 0.5])
    xs[1, 3:6] = (NEAR_HORIZONTAL_RAD, -NEAR_HORIZONTAL_RAD, 1.0)  # at the threshold; yaw does not count
    assert verdict(claim_near_horizontal, make_run(1, TS3, xs)) == "reproduced"
    xs[2, 4] = 2 * NEAR_HORIZONTAL_RAD
    assert verdict(claim_near_horizontal, make_run(1, TS3, xs)) == "contradicted"
    start_tilted = _approach(p1, [3.0, 2.0, 0.5])
    start_tilted[0, 3] = -0.2  # the initial attitude counts too
    assert verdict(claim_near_horizontal, make_run(1, TS3, start_tilted)) == "contradicted"


def test_constraints_respected(p1):
    xs = _approach(p1, [3.0, 2.0, 0.5], vel=(0.999, -0.999, 0.5, 0.9, -0.9, 0.0))
    xs[1, 3:6] = (0.7, -0.7, 1.5)  # below amax = (π/4, π/4, π/2)
    assert verdict(claim_constraints_respected, make_run(1, TS3, xs)) == "reproduced"
    rides = xs.copy()
    rides[2, 6] = 1 - 1e-9  # still inside: respected
    assert verdict(claim_constraints_respected, make_run(1, TS3, rides)) == "reproduced"
    for i, value in ((7, -1.0), (3, np.pi / 4), (5, -np.pi / 2)):  # a velocity or an angle at its bound
        bad = xs.copy()
        bad[1, i] = value
        assert verdict(claim_constraints_respected, make_run(1, TS3, bad)) == "contradicted", i
    left = make_run(1, TS3, xs, outcome=lb.OUTCOMES.index("left_domain"))
    assert verdict(claim_constraints_respected, left) == "contradicted"


def test_inputs_bounded(p1):
    xs = _approach(p1, [3.0, 2.0, 0.5])
    run = make_run(1, TS3, xs)  # U = 1 N everywhere, all defined
    assert verdict(claim_inputs_bounded, run) == "reproduced"
    for j in (0, 1):  # U1x or U1y undefined once
        U_ok = np.ones((3, 6), bool)
        U_ok[2, j] = False
        assert verdict(claim_inputs_bounded, make_run(1, TS3, xs, U_ok=U_ok)) == "contradicted", j
    big = run.U.copy()
    big[1, 2] = 2e3  # |U1z| above 1e3 N
    assert verdict(claim_inputs_bounded, run._replace(U=big)) == "contradicted"
    torque = run.U.copy()
    torque[1, 3] = 2e3  # only the thrust components count against 1e3 N
    assert verdict(claim_inputs_bounded, run._replace(U=torque)) == "reproduced"
    # The evidence names t = 0 only when the inputs are undefined there, and says when none is.
    ev = lambda r: claim_inputs_bounded(1, r, finished=True, span="", r_tau=1.0)["evidence"]  # noqa: E731
    assert ev(run).startswith("U1x, U1y defined at every saved time; ")
    U_ok = np.ones((3, 6), bool)
    U_ok[2, 1] = False
    assert "at 1 saved (time, input) pairs; " in ev(make_run(1, TS3, xs, U_ok=U_ok))
    U_ok[0, 0] = False
    assert "at 2 saved (time, input) pairs, including t = 0; " in ev(make_run(1, TS3, xs, U_ok=U_ok))


def test_physical_realizability(p1):
    xs = _approach(p1, [3.0, 2.0, 0.5], vel=(0.0,) * 6)  # level attitude
    hover = make_run(1, TS3, xs)  # zero accelerations: m·g = 19.6 N straight up, one thrust delivers it
    assert verdict(claim_physical_realizability, hover) == "reproduced"
    sideways = np.tile([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], (3, 1))  # a level body z-axis delivers none of it
    assert verdict(claim_physical_realizability, make_run(1, TS3, xs, acc=sideways)) == "contradicted"
    heavy = np.tile([0.0, 0.0, 15.0, 0.0, 0.0, 0.0], (3, 1))  # 2·(15 + 9.8) = 49.6 N > thrust_max = 39.2 N
    assert verdict(claim_physical_realizability, make_run(1, TS3, xs, acc=heavy)) == "contradicted"


# ---- runs checked by a second integration (reproduce(verify=True)) ----------------------------------


def _parted(p1, xs, *, parted_at, axis_until, ts=None, outcome="unresolved", L_parted_at=None):
    """A run whose verification partner (to 1 mm + 1e-6·|e|) parts from it at ``parted_at``, its axes
    confirmed until ``axis_until`` (3,), its L until ``L_parted_at`` (default: ``parted_at``)."""
    ts = np.arange(len(xs), dtype=float) if ts is None else ts
    L = np.linspace(1e4, 9e3, len(ts))  # far above the trap level (≈ 334): no certificate keeps it inside
    run = make_run(1, ts, xs, outcome=lb.OUTCOMES.index(outcome), t1=float(ts[-1]), L=L)
    L_at = parted_at if L_parted_at is None else L_parted_at
    tr = run.traj._replace(parted_at=np.float64(parted_at), L_parted_at=np.float64(L_at))
    partner = {"verify_atol": 1e-3, "verify_rtol": 1e-6}
    return run._replace(traj=tr, axis_trusted_until=np.asarray(axis_until, float), partner=partner)


def _offsets(p1, es):
    return np.array([state(p1, e=e, vel=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0)) for e in es])


def test_axis_parted_at_finds_each_axis_and_the_unconfirmed_rest(p1):
    s = lb.Settings(formulation="natural", solver="tsit5", n_save=5)
    ts = np.arange(5.0)
    base = [(3.0, 2.0, 1.0), (2.0, 1.0, 0.5), (1.0, 0.5, 0.2), (0.5, 0.2, 0.1), (0.2, 0.1, 0.0)]
    moved = [list(e) for e in base]
    moved[2][0] += 1e-3  # x parts at t = 2
    moved[3][2] -= 1e-3  # z parts at t = 3
    a = make_traj(p1, ts, _offsets(p1, base), formulation="natural")
    b = make_traj(p1, ts, _offsets(p1, moved), formulation="natural")
    assert list(np.asarray(axis_parted_at(a, b, p1, s, s))) == [2.0, np.inf, 3.0]
    assert float(verify_trajectories(a, b, p1, s, s).parted_at) == 2.0  # the whole position: the first axis
    # positions are not compared once the mirror model takes over: no axis is confirmed after it
    modelled = a._replace(modelled_from=np.float64(2.5))
    assert list(np.asarray(axis_parted_at(modelled, b, p1, s, s))) == [2.0, 2.5, 2.5]
    # b stops after t = 1: every axis of a is unconfirmed from t = 2 on
    short = make_traj(p1, ts, _offsets(p1, base), formulation="natural", valid=[1, 1, 0, 0, 0])
    assert list(np.asarray(axis_parted_at(a, short, p1, s, s))) == [2.0, 2.0, 2.0]


def test_claims_of_a_parted_run_use_the_part_before_the_parting(p1):
    # arrives at t = 2; tilts past the near-horizontal threshold at t = 4, after the parting at t = 3
    xs = _approach(p1, [5.0, 2.0, 0.5, 0.4, 0.3])
    xs[4, 3] = 0.5
    run = _parted(p1, xs, parted_at=3.0, axis_until=[3.0, 3.0, 3.0])
    rows = {r["key"]: r for r in evaluate_claims(1, run)}
    assert rows["near_horizontal"]["verdict"] == "reproduced"  # the tilt at t = 4 is not a result
    assert "parts from this one at t = 3" in rows["near_horizontal"]["evidence"]
    assert rows["hovering"]["verdict"] == "unresolved"  # inside since t = 2 up to the parting, L above the trap
    # the same run unchecked: the tilt counts
    plain = {r["key"]: r["verdict"] for r in evaluate_claims(1, make_run(1, np.arange(5.0), xs))}
    assert plain["near_horizontal"] == "contradicted"
    # a saved time at the parting itself is not confirmed
    at = {r["key"]: r["verdict"] for r in evaluate_claims(1, _parted(p1, xs, parted_at=4.0, axis_until=[4.0] * 3))}
    assert at["near_horizontal"] == "reproduced"
    # max_steps is not relabelled by the partner, but its parting counts all the same
    ms = _parted(p1, xs, parted_at=3.0, axis_until=[3.0] * 3, outcome="max_steps")
    assert {r["key"]: r["verdict"] for r in evaluate_claims(1, ms)}["near_horizontal"] == "reproduced"
    # parted before the second saved time: nothing is confirmed, nothing is measured
    early = {r["key"]: r for r in evaluate_claims(1, _parted(p1, xs, parted_at=1.0, axis_until=[1.0] * 3))}
    assert all(early[k]["verdict"] == "unresolved" for k in RUN_KEYS)
    assert "before its second saved time" in early["near_horizontal"]["evidence"]


def test_the_L_claim_is_measured_where_L_is_confirmed(p1):
    """L is verified on its own: the L̇ ≤ 0 row reads L up to ``L_parted_at``, also past the positions'
    parting, and not after it; a verified run whose L is confirmed to the end is measured over all of it."""
    xs = _approach(p1, [5.0, 2.0, 0.5, 0.4, 0.3])
    L = np.array([9.0, 8.0, 7.0, 9.5, 6.0])  # rises at t = 3 (after the positions part at t = 2)

    def row(parted_at, L_parted_at, outcome="unresolved"):
        run = _parted(p1, xs, parted_at=parted_at, axis_until=[parted_at] * 3, outcome=outcome, L_parted_at=L_parted_at)
        run = run._replace(traj=run.traj._replace(L=L))
        return {r["key"]: r for r in evaluate_claims(1, run)}["lyapunov_nonincreasing"]

    assert row(2.0, 3.0)["verdict"] == "reproduced"  # L confirmed on t = 0..2 only: the rise is not a result
    confirmed = row(2.0, np.nan)  # L confirmed to the end: the rise at t = 3 counts
    assert confirmed["verdict"] == "contradicted" and "to the end" in confirmed["evidence"]
    late = row(2.0, 4.0)
    assert late["verdict"] == "contradicted" and late["measured"]["L_confirmed_until"] == 3.0
    assert row(2.0, 1.0)["verdict"] == "unresolved"  # one saved time before the L parting
    # a run whose positions are confirmed but whose L parts (e.g. at a mirror model's take-over)
    whole = row(np.nan, 3.0, outcome="converged")
    assert whole["verdict"] == "reproduced" and "before t = 3 s" in whole["evidence"]
    # unverified: the whole run, as before
    plain = {r["key"]: r for r in evaluate_claims(1, make_run(1, np.arange(5.0), xs, L=L))}
    assert plain["lyapunov_nonincreasing"]["verdict"] == "contradicted"


def test_hovering_of_a_parted_run_is_decided_by_a_confirmed_axis(p1):
    # x and z part at t = 3 (just after the arrival at t = 2); y, the approach axis, is confirmed until t = 6
    es = [(0.0, -5.0, 0.0), (0.0, -2.0, 0.0), (0.0, -0.5, 0.0), (0.3, 0.5, 0.2), (0.9, 1.5, 0.1), (2.0, 2.5, 3.0)]
    es += [(4.0, 3.5, 5.0), (6.0, 4.5, 7.0)]
    xs = _offsets(p1, es)
    row = {r["key"]: r for r in evaluate_claims(1, _parted(p1, xs, parted_at=3.0, axis_until=[3.0, 6.0, 3.0]))}
    hov = row["hovering"]
    assert hov["verdict"] == "contradicted"
    assert hov["measured"]["confirmed_axis"] == "y" and hov["measured"]["confirmed_axis_offset_m"] == 2.5  # t = 5
    # y confirmed only until t = 4 (where it is 0.5 m out, inside r_τ): the far x and z are not results
    unsure = {r["key"]: r for r in evaluate_claims(1, _parted(p1, xs, parted_at=3.0, axis_until=[3.0, 4.0, 3.0]))}
    assert unsure["hovering"]["verdict"] == "unresolved"
    # the arrival itself must be confirmed: here it comes after the parting at t = 2
    late = {r["key"]: r for r in evaluate_claims(1, _parted(p1, xs, parted_at=2.0, axis_until=[2.0, 6.0, 2.0]))}
    assert late["hovering"]["verdict"] == "unresolved"
    # an axis out by less than r_τ + the verification tolerance (1 mm) does not count
    near = [list(e) for e in es]
    near[4] = (0.0, 1.0005, 0.0)
    near[5] = near[6] = near[7] = (0.0, 0.9, 0.0)
    row = {
        r["key"]: r
        for r in evaluate_claims(1, _parted(p1, _offsets(p1, near), parted_at=3.0, axis_until=[3.0, 8.0, 3.0]))
    }
    assert row["hovering"]["verdict"] == "unresolved"
    # an axis beyond r_τ before the arrival does not count
    early = [(0.0, -5.0, 3.0), (0.0, -2.0, 0.0), (0.0, -0.5, 0.0), (0.3, 0.5, 0.2), (0.2, 0.4, 0.1)]
    rows = evaluate_claims(1, _parted(p1, _offsets(p1, early), parted_at=3.0, axis_until=[np.inf, 4.0, np.inf]))
    assert {r["key"]: r["verdict"] for r in rows}["hovering"] == "unresolved"


def test_run_scenario_with_verification_labels_a_parting_and_measures_before_it():
    from lbcs_jax.reproduce import REPRODUCE_SETTINGS, run_scenario

    # a verification tolerance far below the integration error: the two runs part at once
    s = REPRODUCE_SETTINGS._replace(n_save=21, max_steps=20_000, verify_atol=1e-15, verify_rtol=1e-15)
    run = run_scenario(2, t1=2.0, settings=s, verify=True)
    t_p = float(run.traj.parted_at)
    assert run.traj.label == "unresolved" and 0.0 < t_p <= 2.0
    assert run.partner["solver"] == "sundman_dp5" and run.partner["rtol"] == s.rtol / 10
    assert np.all(run.axis_trusted_until >= t_p) and np.min(run.axis_trusted_until) == t_p
    rows = {r["key"]: r for r in evaluate_claims(2, run)}
    for key in ("reaches_target", "near_horizontal", "constraints_respected"):
        assert f"parts from this one at t = {t_p:.6g} s" in rows[key]["evidence"]
    # L is verified on its own (to lyap_atol + verify_L_rtol·|L|): confirmed over the whole run here
    assert np.isnan(float(run.traj.L_parted_at)) and "to the end" in rows["lyapunov_nonincreasing"]["evidence"]
    # the same run unchecked keeps its label and is measured over the whole horizon
    plain = run_scenario(2, t1=2.0, settings=s)
    assert plain.partner is None and plain.traj.label == "not_converged"


# ---- the robustness row: the paper's "robust control laws" flown (lbcs_jax.robustness_claim) ---------

ROBUST_CASES = ("sampled", "rotor_limits", "mass_plus", "mass_minus", "wind", "all_mass_plus", "all_mass_minus")
CASE_KEYS = {
    "label",
    "violation_time_s",
    "violation_constraint",
    "violation_excess",
    "saturation_fraction",
    "t_end_s",
    "final_distance_m",
    "min_distance_m",
    "t_first_inside_s",
    "description",
}


def implemented_run(n, dists, *, label="not_converged", t_end=None, violation=None, sat=0.0, ts=None):
    """A hand-built :class:`~lbcs_jax.sampled.ImplementedRun` of scenario ``n`` whose saved positions are
    ``dists`` metres below the target; ``violation`` = (time, constraint name, excess) or None."""
    from lbcs_jax.sampled import CONSTRAINT_NAMES, IMPLEMENTED_OUTCOMES, ImplementedRun

    sc = lb.scenario(n)
    k = len(dists)
    ts = np.linspace(0.0, 1.0 if t_end is None else t_end, k) if ts is None else np.asarray(ts, float)
    xs = np.tile(np.asarray(sc.x0, float), (k, 1))
    xs[:, 0:3] = np.asarray(sc.params.target.tau) - np.outer(dists, [0.0, 0.0, 1.0])
    t, c, ex = (np.nan, -1, np.nan) if violation is None else (violation[0], -1, violation[2])
    c = -1 if violation is None else CONSTRAINT_NAMES.index(violation[1])
    return ImplementedRun(
        ts=ts,
        xs=xs,
        L=np.ones(k),
        valid=np.ones(k, bool),
        outcome=np.int32(IMPLEMENTED_OUTCOMES.index(label)),
        t_end=np.float64(ts[-1]),
        x_end=xs[-1],
        final_distance=np.float64(dists[-1]),
        violation_time=np.float64(t),
        violation_constraint=np.int32(c),
        violation_excess=np.float64(ex),
        saturation_fraction=np.float64(sat),
        rotor_saturation=np.zeros(4),
        max_omega2=np.full(4, np.nan),
        n_samples=np.int32(k),
        n_held=np.int32(0),
        max_L_rise=np.float64(0.0),
        min_margin=np.float64(0.1),
    )


def reaching(n=1, t_end=120.0):
    return implemented_run(n, [85.0, 40.0, 0.5, 0.3], t_end=t_end, label="converged")


def row_with(runs_by_case, n=1, conditions=None):
    """The robustness row with each case's run taken from ``runs_by_case`` (name → run; missing: reaching)."""
    from lbcs_jax.robustness_claim import ROBUSTNESS_CONDITIONS, claim_robust_as_flown, robustness_cases

    cond = ROBUSTNESS_CONDITIONS if conditions is None else conditions
    by_imp = {repr(imp): name for name, (_, imp) in robustness_cases(cond).items()}

    def runner(x0, params, t1, imp, settings):
        return runs_by_case.get(by_imp[repr(imp)], reaching(n))

    return claim_robust_as_flown(n, cond, runner=runner)


def test_the_robustness_conditions_are_the_stated_ones():
    """The row's defaults are what the table says: 500 Hz without delay, T/W 2, mass ±10 %, a 2 m/s wind as
    0.245 N (½ ρ C_d·A v²), 120 s, past both reach deadlines; a wrong conversion or a lost case fails."""
    from lbcs_jax import reproduce as rp
    from lbcs_jax.robustness_claim import (
        PAPER_REACH_TIME,
        ROBUSTNESS_CONDITIONS,
        reach_deadline,
        robustness_cases,
        wind_force,
    )

    c = ROBUSTNESS_CONDITIONS
    assert (c.control_rate_hz, c.delay_periods, c.thrust_to_weight) == (500, 0, 2)
    assert (c.mass_error, c.wind_speed_mps) == (0.1, 2)
    assert np.allclose(wind_force(), [0.5 * 1.225 * 0.1 * 4.0, 0.0, 0.0]) and abs(wind_force()[0] - 0.245) < 1e-12
    cases = robustness_cases()
    assert tuple(cases) == ROBUST_CASES
    assert set(cases["sampled"][1].effects()) == {"control_rate_hz"}  # each effect alone on top of the sampled loop
    assert set(cases["rotor_limits"][1].effects()) == {"control_rate_hz", "thrust_to_weight"}
    assert float(cases["mass_plus"][1].m_factor) == 1.1 and float(cases["mass_minus"][1].m_factor) == 0.9
    assert set(cases["all_mass_minus"][1].effects()) == {"control_rate_hz", "thrust_to_weight", "m_factor", "wind"}
    assert PAPER_REACH_TIME == rp.PAPER_REACH_TIME
    assert reach_deadline(1) == pytest.approx(99.0) and reach_deadline(2) == pytest.approx(97.9)
    assert c.t1 > max(reach_deadline(1), reach_deadline(2))
    # reproduce takes them as a keyword-only parameter, the default these conditions; the row is registered
    import inspect

    p = inspect.signature(rp.reproduce).parameters["robustness"]
    assert p.kind is inspect.Parameter.KEYWORD_ONLY and p.default is ROBUSTNESS_CONDITIONS
    assert [f.__name__ for f in rp.IMPLEMENTED_CLAIMS] == ["claim_robust_as_flown"]


def test_a_violation_contradicts_robustness_even_after_an_arrival(monkeypatch):
    """One case leaving D(L) contradicts the claim, although it reached the target first; the wrong answer
    caught: a verdict that ignores the violation and sees every case reach (``reproduced``)."""
    from lbcs_jax.robustness_claim import robustness_verdict

    viol = implemented_run(1, [85.0, 0.5, 0.3, 0.4], t_end=3.0, label="violated", violation=(2.9, "v", 0.02))
    row = row_with({"rotor_limits": viol})
    assert row["verdict"] == "contradicted"
    c = row["measured"]["cases"]["rotor_limits"]
    assert (c["label"], c["violation_constraint"], c["violation_time_s"], c["violation_excess"]) == (
        "violated",
        "v",
        2.9,
        0.02,
    )
    assert c["t_first_inside_s"] == 1.0  # it had arrived
    assert "rotor_limits violates v at 2.9 s" in row["evidence"]

    # the planted bug: a verdict that does not look at the violation reads the same cases as reproduced
    def ignores_violation(cases, deadline_s):
        return robustness_verdict({k: dict(v, label="converged") for k, v in cases.items()}, deadline_s)

    assert ignores_violation(row["measured"]["cases"], 99.0)[0] == "reproduced" != row["verdict"]
    import lbcs_jax.robustness_claim as rc

    monkeypatch.setattr(rc, "robustness_verdict", ignores_violation)  # planted in the row itself: this test fails
    assert row_with({"rotor_limits": viol})["verdict"] == "reproduced"


def test_robustness_is_reproduced_only_when_every_case_holds_and_reaches():
    """All seven cases finite, inside D(L) and within r_τ: ``reproduced``. The wrong answers caught: a case
    that never arrives by the deadline counted as holding (it is ``contradicted``), and one that ends before
    the deadline counted either way (it is ``unresolved``)."""
    row = row_with({})
    assert row["verdict"] == "reproduced"
    assert set(row["measured"]["cases"]) == set(ROBUST_CASES)
    assert all(c["t_first_inside_s"] == 80.0 for c in row["measured"]["cases"].values())
    far = implemented_run(1, [85.0, 60.0, 40.0, 20.0], t_end=120.0)  # finite, no violation, never within r_τ
    assert row_with({"wind": far})["verdict"] == "contradicted"
    short = implemented_run(1, [85.0, 60.0, 40.0, 20.0], t_end=50.0)  # stops before the 99 s deadline
    assert row_with({"wind": short})["verdict"] == "unresolved"
    # a violation elsewhere still decides it
    viol = implemented_run(1, [85.0, 84.9], t_end=0.05, label="violated", violation=(0.05, "u", 0.01))
    assert row_with({"wind": short, "sampled": viol})["verdict"] == "contradicted"


def test_a_nonfinite_case_leaves_robustness_unresolved():
    """A case the integration could not follow decides nothing: ``unresolved``, not ``reproduced`` (all the
    others reach) nor ``contradicted``; a violation with no finite time is no evidence either. The row stays
    strict JSON (NaN as null)."""
    import json

    nan_run = implemented_run(1, [85.0, 40.0, np.nan], t_end=10.0, label="nonfinite")
    row = row_with({"mass_minus": nan_run})
    assert row["verdict"] == "unresolved" and "mass_minus is nonfinite" in row["evidence"]
    assert row["measured"]["cases"]["mass_minus"]["final_distance_m"] is None
    json.dumps(row, allow_nan=False)
    no_time = implemented_run(1, [85.0, 40.0, 0.5], t_end=10.0, label="violated", violation=(np.nan, "u", 0.1))
    assert row_with({"sampled": no_time})["verdict"] == "unresolved"


def test_the_robustness_row_has_the_claims_fields_and_is_strict_json():
    """Same fields as every claims row, a quote of the paper's words, the conditions and per case the
    numbers; serialisable with ``allow_nan=False`` and shown in claims.md."""
    import json

    from lbcs_jax.reproduce import _claims_markdown

    viol = implemented_run(2, [133.0, 133.0], t_end=0.18, label="violated", violation=(0.18, "u", 0.0155), sat=0.88)
    row = row_with({"rotor_limits": viol}, n=2)
    assert set(row) == {"key", "claim", "where", "measured", "verdict", "evidence"} and row["key"] == "robust_as_flown"
    assert "robustness and the simplicity of the proposed control laws" in row["claim"]
    m = row["measured"]
    assert set(m) == {"conditions", "wind_force_N", "reach_deadline_s", "wall_s", "cases"}
    assert m["conditions"]["control_rate_hz"] == 500.0 and m["reach_deadline_s"] == pytest.approx(97.9)
    assert all(set(c) == CASE_KEYS for c in m["cases"].values())
    assert m["cases"]["rotor_limits"]["saturation_fraction"] == 0.88
    assert "violated (u) at 0.18 s by 0.0155 m/s, rotors saturated 88% of periods" in row["evidence"]
    text = json.dumps(row, allow_nan=False)
    assert json.loads(text)["measured"]["cases"]["sampled"]["violation_time_s"] is None
    md = _claims_markdown({2: [row]}, {})
    assert f"| {row['claim']} | {row['where']} | **contradicted** |" in md


def test_the_robustness_row_of_scenario_1_at_a_short_horizon():
    """A real evaluation (0.3 s per case): scenario 1's sampled loop leaves its vertical speed bound u in
    the first period, and with T/W 2 the saturated rotors let it sink through u at ≈ 0.05 s; the verdict
    is ``contradicted``. The wrong answers caught: no violation detected, the wrong constraint, or a
    verdict that a violation does not decide."""
    from lbcs_jax.robustness_claim import ROBUSTNESS_CONDITIONS, claim_robust_as_flown

    row = claim_robust_as_flown(1, ROBUSTNESS_CONDITIONS._replace(t1=0.3, n_save=31))
    cases = row["measured"]["cases"]
    assert row["verdict"] == "contradicted"
    assert cases["sampled"]["label"] == "violated" and cases["sampled"]["violation_constraint"] == "u"
    assert cases["sampled"]["violation_time_s"] < 2e-3  # within the first 2 ms period
    rl = cases["rotor_limits"]
    assert rl["violation_constraint"] == "u" and 0.03 < rl["violation_time_s"] < 0.08
    assert rl["saturation_fraction"] > 0.9 and cases["sampled"]["saturation_fraction"] == 0.0
