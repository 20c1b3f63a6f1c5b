"""The rows of the claims table (lbcs_jax.claims) on hand-made runs: the claim and where columns, the
measured numbers and evidence text of each row, each verdict's threshold at its edge (strict or not, to the
ulp), how evaluate_claims decides "finished" and words the span and its unresolved override, and
certificate_claims at the scenario's own horizon.

Every expectation is computed by hand here (runs built with the helpers of tests/test_wrong_answers.py,
the documented rule), never by the code under test; no integration. Each test's docstring says first which
wrong answer it catches; where it names mutants, ``mutmut show <name>`` shows that wrong answer as a patch
(scores in docs/testing.md, "Mutation testing").
"""

import math
import sys

import numpy as np
import pytest
from test_wrong_answers import CONVERGED, MAX_STEPS, NOT_CONVERGED, _approach, make_run

import lbcs_jax as lb
from lbcs_jax.certify import trap_level
from lbcs_jax.claims import (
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

claims_mod = sys.modules["lbcs_jax.claims"]
TS4 = np.array([0.0, 30.0, 60.0, 90.0])


def _verdict(claim, run, n=1, finished=True, r_tau=1.0):
    return claim(n, run, finished=finished, span="over the test span", r_tau=r_tau)["verdict"]


# ---- claims: claim_hovering of a run that stopped early (_hovering_stopped) ------------------


def _stopped_inside(p, L_last):
    """A max_steps run inside r_τ since t = 60 s whose last saved L is ``L_last``."""
    xs = _approach(p, [80.0, 50.0, 0.5, 0.3])
    return make_run(1, TS4, xs, outcome=MAX_STEPS, t1=300.0, L=[4 * L_last, 3 * L_last, 2 * L_last, L_last])


def test_hovering_of_a_stopped_run_needs_the_slack_below_the_trap_level():
    """Catches a stopped run judged by its last L without the integration slack: hovering reproduced when L_last is
    under the trap level by less than the slack.

    The saved L is only as accurate as the integration: the trap decides only when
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
    """Catches "below" for "at or below": a stopped run whose L_last + slack equals the trap level left unresolved.

    L_last + slack == trap level counts ("at or below", mutant _hovering_stopped 32)."""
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
    """Catches hovering evidence that quotes another distance than the largest after the arrival, or another arrival
    time.

    80, 50, 20 m before the arrival at 90 s, then 0.5 and 0.2 m (mutants _hovering_finished 4, 6)."""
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
    """Catches a claims row whose claim or where text is missing, replaced, or not scenario 2's own.

    The claim and where columns of every row (mutants claim_* replacing or wrapping them)."""
    p1 = lb.scenario(1).params
    rows = evaluate_claims_unchecked(1, make_run(1, TS4, _approach(p1, [3.0, 2.0, 0.5, 0.2])), True, "", 1.0)
    assert [(r["key"], r["claim"], r["where"]) for r in rows] == CLAIMS_TABLE
    p2 = lb.scenario(2).params
    rows = evaluate_claims_unchecked(2, make_run(2, TS4, _approach(p2, [3.0, 2.0, 0.5, 0.2])), True, "", 1.0)
    assert (rows[2]["claim"], rows[2]["where"]) == ("reach time t_τ ≈ 70 s", "section VI-B")


def test_the_measured_numbers_of_each_row_on_a_hand_made_run():
    """Catches a measured number of a claims row under another key, dropped, or computed from the wrong entries.

    The measured dict of each run row (claims.json), every value worked out by hand below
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
    """Catches ">=" for ">" in inputs_bounded: an input of exactly 1e3 N called contradicted (or 1000.5 N not).

    "exceeds 1e3 N" is strict (mutants claim_inputs_bounded 55, 56)."""
    p = lb.scenario(1).params
    run = make_run(1, TS4, _approach(p, [3.0, 2.0, 0.5, 0.2]))
    for u1z, want in ((1000.0, "reproduced"), (1000.5, "contradicted")):
        U = run.U.copy()
        U[2, 2] = -u1z
        assert _verdict(claim_inputs_bounded, run._replace(U=U)) == want, u1z


def test_constraints_evidence_says_when_a_velocity_rides_its_bound():
    """Catches constraints evidence silent about a velocity margin below 1e-6, or claiming one above it.

    Below a 1e-6 relative velocity margin the evidence says so (mutants claim_constraints_respected 58–60)."""
    p = lb.scenario(1).params
    for w, rides in ((0.9, False), (1 - 1e-7, True)):
        xs = _approach(p, [3.0, 2.0, 0.5, 0.2], vel=(0.0, w, 0.0, 0.0, 0.0, 0.0))
        row = claim_constraints_respected(1, make_run(1, TS4, xs), finished=True, span="(span)", r_tau=1.0)
        assert row["verdict"] == "reproduced"
        tail = "(span): respected, but the velocity rides its bound." if rides else "(w) (span)."
        assert row["evidence"].endswith(tail), row["evidence"]


def test_a_rise_of_exactly_lyap_rtol_is_still_nonincreasing():
    """Catches "<" for "<=": a relative rise of L of exactly lyap_rtol called contradicted.

    "at most Settings().lyap_rtol": a rise of 1 above the running minimum 2e6, relative to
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
    """Catches a wrong earliest arrival the velocity bounds allow (r_τ not subtracted, vmax not divided by, the wrong
    axis).

    max_i (|τ_i − x0_i| − r_τ)/vmax_i, by hand: from (10, −20, 5) to τ = (0, 0, 85) the z axis needs
    (80 − 1)/vmax_z; at vmax = 2 m/s that is 39.5 s (mutants _reach_time_lower_bound 3, 9)."""
    p = lb.scenario(1).params
    run = make_run(1, TS4, _approach(p, [3.0, 2.0, 0.5, 0.2]))
    row = claim_reach_time(1, _with_start(run, (10.0, -20.0, 5.0)), finished=True, span="", r_tau=1.0)
    assert row["measured"]["t_min_allowed_by_bounds_s"] == 79.0
    fast = _with_start(run, (10.0, -20.0, 5.0), vel_max=(2.0,) * 6)
    assert claim_reach_time(1, fast, finished=True, span="", r_tau=1.0)["measured"]["t_min_allowed_by_bounds_s"] == 39.5


def test_a_paper_reach_time_equal_to_the_bound_is_not_contradicted():
    """Catches a paper reach time equal to the bounds' earliest arrival called contradicted (strict for non-strict).

    From z = −6 m the bound is (91 − 1)/1 = 90 s, the paper's t_τ itself: allowed, and an arrival
    at 90 s reproduces it (mutant claim_reach_time 13)."""
    p = lb.scenario(1).params
    run = _with_start(make_run(1, TS4, _approach(p, [80.0, 50.0, 20.0, 0.5])), (0.0, 0.0, -6.0))
    row = claim_reach_time(1, run, finished=True, span="", r_tau=1.0)
    assert row["measured"]["t_min_allowed_by_bounds_s"] == 90.0 and row["verdict"] == "reproduced"


def test_reach_time_window_edges():
    """Catches the ±10 % reach-time window open at its edges, and a run ending exactly at the window's end judged past
    it.

    ±10 % of 90 s: an arrival at 81 s or 99 s is inside the window (|Δ| = 9.0 = 0.1·90 exactly);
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
    """Catches the physical_realizability verdict with a 0.5 threshold moved or made strict the wrong way, or its
    measured numbers and evidence not the summary's.

    The verdict rule on made-up summaries (mutants claim_physical_realizability 16, 19)."""
    monkeypatch.setattr(claims_mod, "summarize_realizability", lambda xs, acc, U, params: _rz(lat, over))
    p = lb.scenario(1).params
    row = claim_physical_realizability(
        1, make_run(1, TS4, _approach(p, [3.0, 2.0, 0.5, 0.2])), finished=True, span="", r_tau=1.0
    )
    assert row["verdict"] == want
    assert row["measured"] == _rz(lat, over)
    delivered = "n/a" if lat is None else f"{lat:.2%}"
    assert row["evidence"].startswith(f"one thrust along the actual body z-axis would deliver a median {delivered} of")


def test_hovering_at_exactly_r_tau_after_the_arrival_stays_inside():
    """Catches a distance of exactly r_τ after the arrival counted as leaving the sphere.

    |x − τ| = r_τ is inside (as for the entry), so it is not leaving (mutant _leaves_after 6)."""
    p = lb.scenario(1).params
    run = make_run(1, TS4, _approach(p, [80.0, 50.0, 0.5, 1.0]))
    assert _verdict(claim_hovering, run) == "reproduced"
    assert _verdict(claim_hovering, run._replace(dist=np.array([80.0, 50.0, 0.5, np.nextafter(1.0, 2.0)]))) == (
        "contradicted"
    )


# ---- claims: evaluate_claims decides "finished" from the label ---------------------------------


@pytest.fixture
def no_certificates(monkeypatch):
    """evaluate_claims without its certificate rows (they compile and run :func:`certify`, which
    decides nothing about the run)."""
    monkeypatch.setattr(claims_mod, "certificate_claims", lambda sc: [])


def test_a_finished_run_is_judged_up_to_t1_whatever_its_last_L(no_certificates):
    """Catches a finished (converged / not_converged) run sent to the stopped-run rule and judged by its last L.

    converged / not_converged runs reached t1: hovering is decided by the distances alone, even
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
    """Catches evidence naming the wrong span, or leaving out the label of a run that stopped early.

    The span text of the evidence: "over [0, t_end] s", plus the label when the integration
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


# ---- claims: certificate_claims is asked about the scenario's own horizon ----------------------


def test_the_rest_claim_is_decided_at_the_scenario_horizon():
    """Catches certificate_claims deciding the rest claim at another horizon than the scenario's t1.

    Scenario 1 starts 85 m below τ with |w| ≤ 1 m/s: nothing is at rest at the target after 10 s,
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
    """Catches the unresolved override changing the verdict but keeping (or dropping) the old evidence.

    The unresolved override rewrites the evidence too (mutants evaluate_claims 33, 34)."""
    p = lb.scenario(1).params
    ts = np.array([0.0, 30.0, 60.0, 90.0, 120.0])
    run = make_run(1, ts, _approach(p, [80.0, 50.0, 20.0, 0.5, 0.2]), outcome=lb.OUTCOMES.index("left_domain"))
    rows = evaluate_claims(1, run)
    assert len(rows) == 8
    for r in rows:
        assert r["verdict"] == "unresolved"
        assert r["evidence"].startswith("the run is labelled left_domain, so no measurement of it is trusted; ")
        assert len(r["evidence"]) > len("the run is labelled left_domain, so no measurement of it is trusted; ")
