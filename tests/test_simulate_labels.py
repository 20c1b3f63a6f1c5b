"""What lbcs_jax.simulate says about a run, on hand-built trajectories: verification_partner's tolerances
(each exactly ten times tighter), verify_trajectories in natural coordinates and over the part both runs
reached, and the Trajectory fields label_solution returns (the natural states of the reached part, a state
on the boundary of D(L), the first rise of L and its tolerance, the converged tolerances per channel).

Expectations by hand (states from tests/test_wrong_answers.py, L from lbcs_jax.paper.lyapunov), never from
the code under test; no integration. Each test's docstring says first which wrong answer it catches; where
it names mutants, ``mutmut show <name>`` shows that wrong answer as a patch.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_wrong_answers import make_traj, state

import lbcs_jax as lb
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.simulate import (
    CROSSING_SOLVERS,
    IMPLICIT_SOLVERS,
    SOLVERS,
    label_solution,
    verification_partner,
    verify_trajectories,
)

# ---- simulate: the default verification partner -------------------------------------------------


@pytest.mark.parametrize("solver", sorted(SOLVERS) + list(CROSSING_SOLVERS))
def test_the_partner_is_ten_times_tighter_in_every_tolerance(solver):
    """Catches a verification partner whose tolerances are not exactly ten times tighter (÷ 11, unchanged), or that sets
    a Newton tolerance left at None.

    rtol, atol and the Newton tolerances that are set, each ÷ 10; a Newton tolerance left at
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
    """Catches verify_trajectories blind to a position difference in natural coordinates (no params, so no τ).

    In natural coordinates the position error needs params (τ): 2e-3 m apart in y is a parting
    at the first saved time (mutants verify_trajectories 4, 14 pass None for params)."""
    p = lb.scenario(1).params
    s = lb.Settings(formulation="natural", solver="kvaerno5", n_save=5)
    same = verify_trajectories(_line(p, "natural"), _line(p, "natural"), p, s, verification_partner(s))
    assert lb.OUTCOMES[int(same.outcome)] == "converged" and float(same.verify_max_diff) == 0.0
    apart = verify_trajectories(_line(p, "natural"), _line(p, "natural", dy=2e-3), p, s, verification_partner(s))
    assert lb.OUTCOMES[int(apart.outcome)] == "unresolved" and float(apart.parted_at) == 0.0
    assert float(apart.verify_max_diff) == pytest.approx(2e-3, rel=1e-9)


def test_verify_measures_the_difference_only_where_both_runs_reached():
    """Catches a verification difference measured where only one of the two runs reached.

    A run that stopped after 3 saved times against a partner that went on: the largest
    difference is over the common part, 0 here (mutant verify_trajectories 23: a.valid | b.valid)."""
    p = lb.scenario(1).params
    s = lb.Settings(n_save=5)
    a = _line(p, "barrier", valid=[True, True, True, False, False])
    tr = verify_trajectories(a, _line(p, "barrier"), p, s, verification_partner(s))
    assert float(tr.verify_max_diff) == 0.0 and np.isnan(float(tr.parted_at))


# ---- simulate: label_solution's Trajectory fields -------------------------------------------------


def test_label_solution_returns_the_natural_states_of_the_reached_part():
    """Catches Trajectory fields of a stopped run from the wrong rows: internal for natural states, rows past the stop
    not NaN, an end state or step counts not the stop's.

    A barrier-coordinate run stopped (max_steps) after the 2nd of 3 saved times: xs are the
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
    """Catches a state on the boundary of D(L) counted inside (closed for open), a wrong min_margin, and an end state on
    the boundary not left_domain.

    Natural coordinates: the 2nd of 3 saved states has φ = φmax (margin exactly 0, outside the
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
    """Catches a rise of L dated at a later rise than the first, or a max_L_rise other than the largest rise above the
    running minimum.

    Distances 3, 1, 2, 2.5 m: L (lbcs_jax.lyapunov) falls, then rises at the 3rd saved time and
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
    """Catches integration noise in L (a rise below lyap_atol + lyap_rtol·|L|) labelled lyapunov_increase.

    A rise of L by ~1e-8·L, below lyap_atol + lyap_rtol·|L|, is integration noise, not an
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
    """Catches converged tolerances read from the wrong channels or made strict, and event_time, parted_at or
    verify_max_diff set on a run that answers.

    At τ: a rate of 0.03 rad/s is within rate_tol = 0.05 even when speed_tol is 0.01 (speeds are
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
