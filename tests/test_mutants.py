"""Tests that kill the mutants mutmut found surviving in the modules users read (issue 20).

Each test names the mutant(s) it was written against (``mutmut show <name>``); every expectation
is computed by hand here (hand-built runs and trajectories, the documented rule), not by the code
under test. docs/testing.md ("Mutation testing") lists the survivors and the verdict on each.
"""

import math
import sys

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_wrong_answers import CONVERGED, MAX_STEPS, NOT_CONVERGED, _approach, make_run, make_traj, state

import lbcs_jax as lb
from lbcs_jax.certify import trap_level
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.reproduce import (
    certificate_claims,
    claim_constraints_respected,
    claim_hovering,
    claim_inputs_bounded,
    claim_lyapunov_nonincreasing,
    claim_physical_realizability,
    claim_reach_time,
    evaluate_claims,
    evaluate_claims_unchecked,
)
from lbcs_jax.simulate import (
    CROSSING_SOLVERS,
    IMPLICIT_SOLVERS,
    SOLVERS,
    label_solution,
    verification_partner,
    verify_trajectories,
)

repro_mod = sys.modules["lbcs_jax.reproduce"]
TS4 = np.array([0.0, 30.0, 60.0, 90.0])


def _verdict(claim, run, n=1, finished=True, r_tau=1.0):
    return claim(n, run, finished=finished, span="over the test span", r_tau=r_tau)["verdict"]


# ---- reproduce: claim_hovering of a run that stopped early (_hovering_stopped) ------------------


def _stopped_inside(p, L_last):
    """A max_steps run inside r_τ since t = 60 s whose last saved L is ``L_last``."""
    xs = _approach(p, [80.0, 50.0, 0.5, 0.3])
    return make_run(1, TS4, xs, outcome=MAX_STEPS, t1=300.0, L=[4 * L_last, 3 * L_last, 2 * L_last, L_last])


def test_hovering_of_a_stopped_run_needs_the_slack_below_the_trap_level():
    """The saved L is only as accurate as the integration: the trap decides only when
    L_last + lyap_atol + lyap_rtol·|L_last| ≤ trap level (mutants _hovering_stopped 18, 19, 31)."""
    p = lb.scenario(1).params
    s = lb.Settings()
    trap = float(trap_level(p.target.radius, p))
    slack = s.lyap_atol + s.lyap_rtol * trap  # ≈ 3.3e-4 at trap ≈ 333.9
    assert slack > 1e-4
    # below the trap level by less than the slack: undecided
    assert _verdict(claim_hovering, _stopped_inside(p, trap - 1e-4), finished=False) == "unresolved"
    # below it by more than the slack: the trap keeps the vehicle inside
    assert _verdict(claim_hovering, _stopped_inside(p, trap - 3 * slack), finished=False) == "reproduced"


def test_hovering_of_a_stopped_run_at_exactly_the_trap_level_with_slack():
    """L_last + slack == trap level counts ("at or below", mutant _hovering_stopped 32)."""
    p = lb.scenario(1).params
    s = lb.Settings()
    trap = float(trap_level(p.target.radius, p))
    guess = (trap - s.lyap_atol) / (1 + s.lyap_rtol)
    hits = [
        y
        for y in (guess + i * math.ulp(guess) for i in range(-40, 41))
        if y + (s.lyap_atol + s.lyap_rtol * abs(y)) == trap
    ]
    assert hits
    assert _verdict(claim_hovering, _stopped_inside(p, hits[0]), finished=False) == "reproduced"


def test_hovering_evidence_of_a_finished_run_is_the_largest_distance_after_the_arrival():
    """80, 50, 20 m before the arrival at 90 s, then 0.5 and 0.2 m (mutants _hovering_finished 4, 6)."""
    p = lb.scenario(1).params
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    row = claim_hovering(
        1, make_run(1, ts, _approach(p, [80.0, 50.0, 20.0, 0.5, 0.2])), finished=True, span="", r_tau=1.0
    )
    assert row["verdict"] == "reproduced"
    assert row["evidence"] == "after t = 90.0 s the distance stays ≤ 0.5 m up to t1 = 120 s."


# The claims table as users read it (claims.md): key, claim, where, per the paper's sections.
CLAIMS_TABLE = [
    ("lyapunov_nonincreasing", "L̇ ≤ 0 along the closed loop", "eq. (29)"),
    ("reaches_target", "a smooth trajectory from the initial position to the target", "abstract, section VI"),
    ("reach_time", "reach time t_τ ≈ 90 s", "Fig. 5 caption"),
    ("hovering", "hovers about the target after arrival", "section VI-A, Figs. 5–6, 12–13"),
    ("near_horizontal", "near-horizontal attitude en route", "abstract, section VI"),
    ("constraints_respected", "angle and velocity constraints respected", "section III-B, Theorem 2"),
    ("inputs_bounded", "bounded, continuous control inputs", "eq. (30), Figs. 10–11, 17–18"),
    (
        "physical_realizability",
        "the decoupled inputs U1x, U1y, U1z stand for one rotor thrust U1 (eq. 4)",
        "section II, eqs. (4)–(6)",
    ),
]


def test_the_claims_table_names_each_claim_and_where_the_paper_makes_it():
    """The claim and where columns of every row (mutants claim_* replacing or wrapping them)."""
    p1 = lb.scenario(1).params
    rows = evaluate_claims_unchecked(1, make_run(1, TS4, _approach(p1, [3.0, 2.0, 0.5, 0.2])), True, "", 1.0)
    assert [(r["key"], r["claim"], r["where"]) for r in rows] == CLAIMS_TABLE
    p2 = lb.scenario(2).params
    rows = evaluate_claims_unchecked(2, make_run(2, TS4, _approach(p2, [3.0, 2.0, 0.5, 0.2])), True, "", 1.0)
    assert (rows[2]["claim"], rows[2]["where"]) == ("reach time t_τ ≈ 70 s", "section VI-B")


def test_the_measured_numbers_of_each_row_on_a_hand_made_run():
    """The measured dict of each run row (claims.json), every value worked out by hand below
    (mutants claim_* renaming a key or dropping a value)."""
    p = lb.scenario(1).params  # τ = (0, 0, 85), x0 = 0, r_τ = 1, vmax = 1, amax = (π/4, π/4, π/2)
    xs = _approach(p, [3.0, 2.0, 0.5, 0.2], vel=(0.1, -0.7, 0.2, 0.0, 0.3, 0.0))
    xs[1, 3:6] = (0.01, -0.02, 0.3)
    U_ok = np.ones((4, 6), bool)
    U_ok[3, 1] = U_ok[0, 2] = False  # U1y undefined once, U1z once (only U1x, U1y count)
    U = np.full((4, 6), 0.5)
    U[:, 1] = -0.7
    U[:, 2] = (5.0, -5.0, 4.0, 3.0)
    U[~U_ok] = np.nan  # as inputs_for_accelerations leaves them
    run = make_run(1, TS4, xs, L=[4.0, 3.0, 3.5, 2.0], U_ok=U_ok)._replace(U=U)
    full = {r["key"]: r for r in evaluate_claims_unchecked(1, run, True, "", 1.0)}
    rows = {k: r["measured"] for k, r in full.items()}
    # L rises 0.5 above its running minimum 3.0, relative to min L = 2
    assert rows["lyapunov_nonincreasing"] == {"max_relative_rise": 0.25, "L0": 4.0, "L_end": 2.0}
    assert full["lyapunov_nonincreasing"]["evidence"].endswith("L fell from 4 to 2.")
    assert rows["reaches_target"] == {"min_distance_m": 0.2, "t_first_inside_s": 60.0}
    # 85 m to climb at ≤ 1 m/s, less r_τ: 84 s
    assert rows["reach_time"] == {"t_reach_s": 60.0, "paper_s": 90.0, "t_min_allowed_by_bounds_s": 84.0}
    # 4 saved times over t1 = 90 s: a 30 s grid
    assert "60.0 s (grid 30 s); the paper says 90 s; within ±10% counts as" in full["reach_time"]["evidence"]
    assert rows["hovering"] == {"t_end_s": 90.0, "final_distance_m": pytest.approx(0.2, abs=1e-12)}
    assert rows["near_horizontal"] == {"max_abs_roll_pitch_rad": 0.02, "threshold_rad": 0.05}
    # ψ = 0.3 of ψmax = π/2 is the tightest angle; |w| = 0.7 of 1 the tightest velocity
    assert rows["constraints_respected"] == {
        "min_rel_angle_margin": pytest.approx(1 - 0.6 / np.pi, rel=1e-12),
        "min_rel_velocity_margin": pytest.approx(0.3, rel=1e-12),
        "worst_velocity": "w",
    }
    # |U| = 0.5 N except U1z; an undefined entry does not count in its max
    assert rows["inputs_bounded"] == {
        "saved_times_with_U1x_or_U1y_undefined": 1,
        "max_abs_U": {"U1x": 0.5, "U1y": 0.7, "U1z": 5.0, "U2": 0.5, "U3": 0.5, "U4": 0.5},
    }
    ev = full["inputs_bounded"]["evidence"]
    assert "max |U1x|, |U1y|, |U1z| where defined: 0.5, 0.7, 5 N" in ev
    assert ev.endswith("(the vehicle weighs 19.6 N).")  # m·g = 2 kg · 9.8 m/s²
    assert rows["physical_realizability"]["n_states"] == 4


def test_inputs_above_1e3_newton_contradict_and_at_it_do_not():
    """ "exceeds 1e3 N" is strict (mutants claim_inputs_bounded 55, 56)."""
    p = lb.scenario(1).params
    run = make_run(1, TS4, _approach(p, [3.0, 2.0, 0.5, 0.2]))
    for u1z, want in ((1000.0, "reproduced"), (1000.5, "contradicted")):
        U = run.U.copy()
        U[2, 2] = -u1z
        assert _verdict(claim_inputs_bounded, run._replace(U=U)) == want, u1z


def test_constraints_evidence_says_when_a_velocity_rides_its_bound():
    """Below a 1e-6 relative velocity margin the evidence says so (mutants claim_constraints_respected 58–60)."""
    p = lb.scenario(1).params
    for w, rides in ((0.9, False), (1 - 1e-7, True)):
        xs = _approach(p, [3.0, 2.0, 0.5, 0.2], vel=(0.0, w, 0.0, 0.0, 0.0, 0.0))
        row = claim_constraints_respected(1, make_run(1, TS4, xs), finished=True, span="(span)", r_tau=1.0)
        assert row["verdict"] == "reproduced"
        tail = "(span): respected, but the velocity rides its bound." if rides else "(w) (span)."
        assert row["evidence"].endswith(tail), row["evidence"]


def test_a_rise_of_exactly_lyap_rtol_is_still_nonincreasing():
    """ "at most Settings().lyap_rtol": a rise of 1 above the running minimum 2e6, relative to
    min L = 1e6, is 1/1e6 == 1e-6 exactly in floating point (mutant claim_lyapunov_nonincreasing 15)."""
    assert lb.Settings().lyap_rtol == 1e-6 and 1.0 / 1e6 == 1e-6
    p = lb.scenario(1).params
    xs = _approach(p, [3.0, 2.0, 0.5, 0.2])
    claim = claim_lyapunov_nonincreasing
    assert _verdict(claim, make_run(1, TS4, xs, L=[4e6, 2e6, 2e6 + 1, 1e6])) == "reproduced"
    assert _verdict(claim, make_run(1, TS4, xs, L=[4e6, 2e6, 2e6 + 2, 1e6])) == "contradicted"


def _with_start(run, x0_pos, **params):
    """``run`` with the scenario's x0 position (and make_params overrides) replaced."""
    sc = lb.scenario(1, t1=run.scenario.t1, **params)
    return run._replace(scenario=sc._replace(x0=sc.x0.at[:3].set(x0_pos)))


def test_the_earliest_arrival_the_velocity_bounds_allow():
    """max_i (|τ_i − x0_i| − r_τ)/vmax_i, by hand: from (10, −20, 5) to τ = (0, 0, 85) the z axis needs
    (80 − 1)/vmax_z; at vmax = 2 m/s that is 39.5 s (mutants _reach_time_lower_bound 3, 9)."""
    p = lb.scenario(1).params
    run = make_run(1, TS4, _approach(p, [3.0, 2.0, 0.5, 0.2]))
    row = claim_reach_time(1, _with_start(run, (10.0, -20.0, 5.0)), finished=True, span="", r_tau=1.0)
    assert row["measured"]["t_min_allowed_by_bounds_s"] == 79.0
    fast = _with_start(run, (10.0, -20.0, 5.0), vel_max=(2.0,) * 6)
    assert claim_reach_time(1, fast, finished=True, span="", r_tau=1.0)["measured"]["t_min_allowed_by_bounds_s"] == 39.5


def test_a_paper_reach_time_equal_to_the_bound_is_not_contradicted():
    """From z = −6 m the bound is (91 − 1)/1 = 90 s, the paper's t_τ itself: allowed, and an arrival
    at 90 s reproduces it (mutant claim_reach_time 13)."""
    p = lb.scenario(1).params
    run = _with_start(make_run(1, TS4, _approach(p, [80.0, 50.0, 20.0, 0.5])), (0.0, 0.0, -6.0))
    row = claim_reach_time(1, run, finished=True, span="", r_tau=1.0)
    assert row["measured"]["t_min_allowed_by_bounds_s"] == 90.0 and row["verdict"] == "reproduced"


def test_reach_time_window_edges():
    """±10 % of 90 s: an arrival at 81 s or 99 s is inside the window (|Δ| = 9.0 = 0.1·90 exactly);
    a run that never arrives and ends exactly at the window's end, (1 + 0.1)·90 s, has not run
    past it (mutants claim_reach_time 24, 35)."""
    p = lb.scenario(1).params
    for t_in in (81.0, 99.0):
        run = make_run(1, np.array([0.0, 40.0, t_in]), _approach(p, [80.0, 40.0, 0.5]))
        assert _verdict(claim_reach_time, run) == "reproduced", t_in
    end = (1 + 0.1) * 90.0
    never = make_run(1, np.array([0.0, 50.0, end]), _approach(p, [80.0, 40.0, 5.0]), outcome=NOT_CONVERGED)
    assert _verdict(claim_reach_time, never) == "unresolved"
    past = make_run(1, np.array([0.0, 50.0, np.nextafter(end, 200.0)]), _approach(p, [80.0, 40.0, 5.0]))
    assert _verdict(claim_reach_time, past) == "not reproduced"


def _rz(lat, over):
    """A made-up summarize_realizability result: median delivered fraction, fraction over thrust."""
    return {
        "median_lateral_delivered": lat,
        "fraction_over_thrust": over,
        "n_states_with_lateral_command": 0 if lat is None else 3,
        "median_required_tilt_rad": 0.25,
        "max_actual_tilt_rad": 0.125,
        "thrust_max_N": 39.2,
    }


@pytest.mark.parametrize(
    ("lat", "over", "want"),
    [
        (0.5, 0.5, "reproduced"),  # neither "below 0.5" nor "more than half"
        (np.nextafter(0.5, 0.0), 0.0, "contradicted"),
        (1.0, np.nextafter(0.5, 1.0), "contradicted"),
        (None, 0.5, "reproduced"),  # no horizontal command at all
        (None, 0.75, "contradicted"),
    ],
)
def test_physical_realizability_thresholds(monkeypatch, lat, over, want):
    """The verdict rule on made-up summaries (mutants claim_physical_realizability 16, 19)."""
    monkeypatch.setattr(repro_mod, "summarize_realizability", lambda xs, acc, U, params: _rz(lat, over))
    p = lb.scenario(1).params
    row = claim_physical_realizability(
        1, make_run(1, TS4, _approach(p, [3.0, 2.0, 0.5, 0.2])), finished=True, span="", r_tau=1.0
    )
    assert row["verdict"] == want
    assert row["measured"] == _rz(lat, over)
    delivered = "n/a" if lat is None else f"{lat:.2%}"
    assert row["evidence"].startswith(f"one thrust along the actual body z-axis would deliver a median {delivered} of")


def test_hovering_at_exactly_r_tau_after_the_arrival_stays_inside():
    """|x − τ| = r_τ is inside (as for the entry), so it is not leaving (mutant _leaves_after 6)."""
    p = lb.scenario(1).params
    run = make_run(1, TS4, _approach(p, [80.0, 50.0, 0.5, 1.0]))
    assert _verdict(claim_hovering, run) == "reproduced"
    assert _verdict(claim_hovering, run._replace(dist=np.array([80.0, 50.0, 0.5, np.nextafter(1.0, 2.0)]))) == (
        "contradicted"
    )


# ---- reproduce: evaluate_claims decides "finished" from the label ---------------------------------


@pytest.fixture
def no_certificates(monkeypatch):
    """evaluate_claims without its certificate rows (they compile and run :func:`certify`, which
    decides nothing about the run)."""
    monkeypatch.setattr(repro_mod, "certificate_claims", lambda sc: [])


def test_a_finished_run_is_judged_up_to_t1_whatever_its_last_L(no_certificates):
    """converged / not_converged runs reached t1: hovering is decided by the distances alone, even
    with L far above the trap level (mutants evaluate_claims 4, 6 route them to the stopped-run rule)."""
    p = lb.scenario(1).params
    assert float(trap_level(p.target.radius, p)) < 1e3
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    xs = _approach(p, [80.0, 50.0, 20.0, 0.5, 0.2])
    for outcome in (CONVERGED, NOT_CONVERGED):
        run = make_run(1, ts, xs, outcome=outcome, L=[1e6, 1e5, 1e4, 2e3, 1e3])
        rows = {r["key"]: r for r in evaluate_claims(1, run)}
        assert rows["hovering"]["verdict"] == "reproduced", outcome


def test_the_evidence_names_the_span_measured_and_why_it_ends(no_certificates):
    """The span text of the evidence: "over [0, t_end] s", plus the label when the integration
    stopped early (mutants evaluate_claims 8, 10, 11, 12, 19)."""
    p = lb.scenario(1).params
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    xs = _approach(p, [80.0, 50.0, 20.0, 0.5, 0.2])
    rows = {r["key"]: r for r in evaluate_claims(1, make_run(1, ts, xs))}
    assert "rad over [0, 120] s (threshold" in rows["near_horizontal"]["evidence"]
    stopped = make_run(1, ts[:4], xs[:4], outcome=MAX_STEPS, t1=300.0)
    rows = {r["key"]: r for r in evaluate_claims(1, stopped)}
    assert (
        "rad over [0, 90] s (the integration stopped there: max_steps) (threshold"
        in (rows["near_horizontal"]["evidence"])
    )


# ---- reproduce: certificate_claims is asked about the scenario's own horizon ----------------------


def test_the_rest_claim_is_decided_at_the_scenario_horizon():
    """Scenario 1 starts 85 m below τ with |w| ≤ 1 m/s: nothing is at rest at the target after 10 s,
    so the certificate must say so at t1 = 10 s, and L(t1) ≥ L0 − R·t1 there (up to a rounding
    slack); after 1e9 s it cannot (mutants certificate_claims 4, 7 drop t1)."""
    (row,) = certificate_claims(lb.scenario(1, t1=10.0))
    m = row["measured"]
    assert row["key"] == "at_rest_at_target" and row["verdict"] == "contradicted"
    assert m["L_lower_bound_at_t1"] == pytest.approx(m["L0"] - 10.0 * m["rate_bound"], rel=1e-9)
    assert m["settle_time_bound_s"] > 10.0
    (row,) = certificate_claims(lb.scenario(1, t1=1e9))
    assert row["verdict"] == "unresolved"


def test_an_untrustworthy_run_says_why_in_every_row(no_certificates):
    """The unresolved override rewrites the evidence too (mutants evaluate_claims 33, 34)."""
    p = lb.scenario(1).params
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    run = make_run(1, ts, _approach(p, [80.0, 50.0, 20.0, 0.5, 0.2]), outcome=lb.OUTCOMES.index("left_domain"))
    rows = evaluate_claims(1, run)
    assert len(rows) == 8
    for r in rows:
        assert r["verdict"] == "unresolved"
        assert r["evidence"].startswith("the run is labelled left_domain, so no measurement of it is trusted; ")
        assert len(r["evidence"]) > len("the run is labelled left_domain, so no measurement of it is trusted; ")


# ---- simulate: the default verification partner -------------------------------------------------


@pytest.mark.parametrize("solver", sorted(SOLVERS) + list(CROSSING_SOLVERS))
def test_the_partner_is_ten_times_tighter_in_every_tolerance(solver):
    """rtol, atol and the Newton tolerances that are set, each ÷ 10; a Newton tolerance left at
    None stays None. (The existing check uses pytest.approx with its default abs = 1e-12, which
    accepts atol/11 for atol = 1e-10: mutants verification_partner 9, 17, 22, 36, 40.)"""
    s = lb.Settings(solver=solver, rtol=1e-8, atol=1e-10, n_save=41, newton_rtol=1e-5)
    b = verification_partner(s)
    assert b.rtol == pytest.approx(1e-9, rel=1e-12, abs=0) and b.atol == pytest.approx(1e-11, rel=1e-12, abs=0)
    if solver in CROSSING_SOLVERS:
        assert b.solver == "sundman_dp5" and (b.newton_rtol, b.newton_atol) == (1e-5, None)
    else:
        assert (b.solver in IMPLICIT_SOLVERS) != (solver in IMPLICIT_SOLVERS)
        assert b.newton_rtol == pytest.approx(1e-6, rel=1e-12, abs=0) and b.newton_atol is None
        both = verification_partner(s._replace(newton_atol=1e-7))
        assert both.newton_atol == pytest.approx(1e-8, rel=1e-12, abs=0)


# ---- simulate: verify_trajectories ---------------------------------------------------------------


def _line(p, formulation, valid=None, dy=0.0):
    """Five saved states 3.0, 2.7, ... m from τ along x (and dy along y), in ``formulation``."""
    ts = np.linspace(0.0, 4.0, 5)
    xs = np.array([state(p, e=(3.0 * (1 - k / 10), dy, 0.0)) for k in range(5)])
    return make_traj(p, ts, xs, formulation=formulation, valid=valid)


def test_verify_compares_positions_in_natural_coordinates_too():
    """In natural coordinates the position error needs params (τ): 2e-3 m apart in y is a parting
    at the first saved time (mutants verify_trajectories 4, 14 pass None for params)."""
    p = lb.scenario(1).params
    s = lb.Settings(formulation="natural", solver="kvaerno5", n_save=5)
    same = verify_trajectories(_line(p, "natural"), _line(p, "natural"), p, s, verification_partner(s))
    assert lb.OUTCOMES[int(same.outcome)] == "converged" and float(same.verify_max_diff) == 0.0
    apart = verify_trajectories(_line(p, "natural"), _line(p, "natural", dy=2e-3), p, s, verification_partner(s))
    assert lb.OUTCOMES[int(apart.outcome)] == "unresolved" and float(apart.parted_at) == 0.0
    assert float(apart.verify_max_diff) == pytest.approx(2e-3, rel=1e-9)


def test_verify_measures_the_difference_only_where_both_runs_reached():
    """A run that stopped after 3 saved times against a partner that went on: the largest
    difference is over the common part, 0 here (mutant verify_trajectories 23: a.valid | b.valid)."""
    p = lb.scenario(1).params
    s = lb.Settings(n_save=5)
    a = _line(p, "barrier", valid=[True, True, True, False, False])
    tr = verify_trajectories(a, _line(p, "barrier"), p, s, verification_partner(s))
    assert float(tr.verify_max_diff) == 0.0 and np.isnan(float(tr.parted_at))


# ---- simulate: label_solution's Trajectory fields -------------------------------------------------


def test_label_solution_returns_the_natural_states_of_the_reached_part():
    """A barrier-coordinate run stopped (max_steps) after the 2nd of 3 saved times: xs are the
    hand-made natural states there and NaN after, ts NaN after, x_end / final_distance / steps
    are the stop's (mutants label_solution 15, 17, 24 on xs)."""
    p = lb.scenario(1).params
    s = lb.Settings(n_save=3)  # barrier formulation
    xs = np.array([state(p, e=(3.0, 0.0, 0.0)), state(p, e=(0.0, 2.0, 0.0), ang=(0.1, -0.2, 0.3)), state(p)])
    xs[1, 6:12] = (0.1, -0.2, 0.3, 0.01, -0.02, 0.03)
    ys = np.asarray(jax.vmap(FORMULATIONS["barrier"].to_internal, (0, None))(jnp.asarray(xs), p))
    ts, ts_saved = jnp.array([0.0, 5.0, 10.0]), jnp.array([0.0, 5.0, jnp.inf])
    code = int(diffrax.RESULTS.max_steps_reached._value)
    tr = label_solution(ts, ts_saved, jnp.asarray(ys), 5.0, jnp.asarray(ys[1]), jnp.int32(code), (7, 5, 2), p, s)
    assert tr.label == "max_steps" and list(np.asarray(tr.valid)) == [True, True, False]
    assert tr.outcome.dtype == jnp.int32  # the stored outcome code (mutant label_solution 242)
    np.testing.assert_allclose(np.asarray(tr.xs)[:2], xs[:2], rtol=1e-12, atol=1e-12)
    assert np.all(np.isnan(np.asarray(tr.xs)[2])) and np.all(np.isnan(np.asarray(tr.ys)[2]))
    assert list(np.asarray(tr.ts)[:2]) == [0.0, 5.0] and np.isnan(float(tr.ts[2]))
    np.testing.assert_allclose(np.asarray(tr.x_end), xs[1], rtol=1e-12, atol=1e-12)
    assert float(tr.final_distance) == pytest.approx(2.0, rel=1e-12)
    assert (int(tr.num_steps), int(tr.num_accepted), int(tr.num_rejected)) == (7, 5, 2)
    assert int(tr.solver_result) == code
    assert float(tr.t_end) == 5.0 and float(tr.event_time) == 5.0


def test_label_solution_flags_a_saved_state_on_the_boundary_of_D_L():
    """Natural coordinates: the 2nd of 3 saved states has φ = φmax (margin exactly 0, outside the
    open D(L)); the run ends at rest at τ. It is left_domain from t = 5 s, with L undefined there
    (mutants label_solution 48, 53 on ``inside``, 73 on min_margin, 118, 125 on ``left``)."""
    p = lb.scenario(1).params
    s = lb.Settings(formulation="natural", n_save=3)
    amax = float(p.limits.angle_max[0])
    xs = jnp.asarray(
        np.array([state(p, e=(3.0, 0.0, 0.0)), state(p, e=(1.0, 0.0, 0.0), ang=(amax, 0.0, 0.0)), state(p)])
    )
    ts = jnp.array([0.0, 5.0, 10.0])
    code = int(diffrax.RESULTS.successful._value)
    tr = label_solution(ts, ts, xs, 10.0, xs[2], jnp.int32(code), (3, 3, 0), p, s)
    assert tr.label == "left_domain" and float(tr.event_time) == 5.0
    assert float(tr.min_margin) == 0.0  # 1 − |φ|/φmax at t = 5 s (mutant label_solution 73)
    assert np.isnan(float(tr.L[1])) and np.isfinite(float(tr.L[0])) and np.isfinite(float(tr.L[2]))
    # φ one ulp inside the bound is in D(L); there the barrier term puts L far above L(0): a rise
    inside = xs.at[1, 3].set(np.nextafter(amax, 0.0))
    tr = label_solution(ts, ts, inside, 10.0, inside[2], jnp.int32(code), (3, 3, 0), p, s)
    assert tr.label == "lyapunov_increase" and float(tr.L[1]) > 1e6 * float(tr.L[0])
    assert 0.0 < float(tr.min_margin) < 1e-15
    # every saved state inside, but the end state on the boundary: left_domain at t_end (mutant 125)
    end = xs[2].at[3].set(amax)
    tr = label_solution(ts, ts, xs.at[1, 3].set(0.0), 10.0, end, jnp.int32(code), (3, 3, 0), p, s)
    assert tr.label == "left_domain" and float(tr.event_time) == 10.0


def _natural_run(p, xs, n_save):
    s = lb.Settings(formulation="natural", n_save=n_save)
    xs = jnp.asarray(np.asarray(xs, float))
    ts = jnp.linspace(0.0, 3.0 * (n_save - 1), n_save)
    code = int(diffrax.RESULTS.successful._value)
    return label_solution(ts, ts, xs, ts[-1], xs[-1], jnp.int32(code), (9, 9, 0), p, s), np.asarray(ts)


def test_label_solution_dates_the_first_rise_of_L_and_reports_the_largest():
    """Distances 3, 1, 2, 2.5 m: L (lbcs_jax.lyapunov) falls, then rises at the 3rd saved time and
    again at the 4th; event_time is the 3rd time, max_L_rise is L(2.5 m) − L(1 m)
    (mutants label_solution 104, 106)."""
    p = lb.scenario(1).params
    xs = [state(p, e=(d, 0.0, 0.0)) for d in (3.0, 1.0, 2.0, 2.5)]
    L = [float(lb.paper.lyapunov(jnp.asarray(x), p)) for x in xs]
    assert L[1] < L[0] and L[2] > L[1] * (1 + 1e-3) and L[3] > L[2]  # the premise
    tr, ts = _natural_run(p, xs, 4)
    assert tr.label == "lyapunov_increase" and float(tr.event_time) == ts[2]
    assert float(tr.max_L_rise) == pytest.approx(L[3] - L[1], rel=1e-9)


def test_label_solution_allows_a_rise_below_the_relative_tolerance():
    """A rise of L by ~1e-8·L, below lyap_atol + lyap_rtol·|L|, is integration noise, not an
    increase (mutant label_solution 102 divides lyap_rtol by |L| and flags it)."""
    p = lb.scenario(1).params
    s = lb.Settings()
    x1 = state(p, e=(0.5, 0.0, 0.0))
    L1 = float(lb.paper.lyapunov(jnp.asarray(x1), p))
    # the same state with a slightly larger offset: find one whose L rises by about 1e-8·L1
    dx = 1e-3
    while True:
        x2 = state(p, e=(0.5 + dx, 0.0, 0.0))
        rise = float(lb.paper.lyapunov(jnp.asarray(x2), p)) - L1
        if rise < 1e-8 * L1:
            break
        dx /= 2
    assert s.lyap_atol + s.lyap_rtol / L1 < rise < s.lyap_atol + s.lyap_rtol * L1  # the premise
    tr, _ = _natural_run(p, [state(p, e=(3.0, 0.0, 0.0)), x1, x2], 3)
    assert tr.label == "converged"


def test_label_solution_converged_tolerances_per_channel():
    """At τ: a rate of 0.03 rad/s is within rate_tol = 0.05 even when speed_tol is 0.01 (speeds are
    x[6:9] only); |φ| = angle_tol_frac·φmax exactly is converged ("≤"), |φ| = 0.5 rad > 0.5·π/4 is
    not; either way event_time, parted_at and verify_max_diff are NaN (mutants label_solution 147,
    158, 159; 193–196, 201)."""
    p = lb.scenario(1).params
    amax = float(p.limits.angle_max[0])

    def lab(x, **kw):
        s = lb.Settings(formulation="natural", n_save=3, **kw)
        x = jnp.asarray(x)
        ys, ts = jnp.tile(x, (3, 1)), jnp.array([0.0, 5.0, 10.0])
        tr = label_solution(ts, ts, ys, 10.0, x, jnp.int32(0), (3, 3, 0), p, s)
        # a run that answers has no event time; nothing verified it yet
        assert np.isnan(float(tr.event_time)), tr.label
        assert np.isnan(float(tr.parted_at)) and np.isnan(float(tr.verify_max_diff))
        return tr.label

    assert int(diffrax.RESULTS.successful._value) == 0
    assert lab(state(p, vel=(0.0, 0.0, 0.0, 0.03, 0.0, 0.0)), speed_tol=0.01, rate_tol=0.05) == "converged"
    assert lab(state(p, ang=(0.5 * amax, 0.0, 0.0))) == "converged"
    assert lab(state(p, ang=(0.0, -0.5 * amax, 0.0))) == "converged"
    assert lab(state(p, ang=(0.5, 0.0, 0.0))) == "not_converged"
