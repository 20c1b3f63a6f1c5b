"""Every bound of lbcs_jax.certify against its exact value, and the text of its reports.

Every expectation is computed here by hand, in exact rational arithmetic (``Fraction``) from the
formulas of docs/certificates.md and the module docstring, never by the code under test; the
states' L(x0) comes from ``lyapunov`` (another module). The rounding rule is part of what is tested:
"upper bounds are multiplied by 1 + 1e-12 and lower bounds by 1 − 1e-12" (``ROUNDING_SLACK``), so a
bound must lie on the safe side of its exact value by at least that slack (``_lower``/``_upper``) and
not be looser than a few dozen slacks. Each test's docstring says first which wrong answer it catches,
then the mutants it was written against (``mutmut show lbcs_jax.certify.x_<name>__mutmut_<n>``).

One parameter set, ``P``, has every limit, gain and length distinct and away from 0, 1 and 2, so that
``x**2``, ``x*2`` and ``x**3`` differ, and a small barrier floor (B_min ≈ 1.7), so that the rounding of
B_min shows in the trap level.
"""

import math
from fractions import Fraction as F

import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.certify import (
    DEFAULT_TOLERANCES,
    Certificate,
    Modes,
    _match_channels,
    barrier_floor,
    certificate,
    certificate_report,
    dissipation_rate_bound,
    equilibrium,
    lyapunov_band,
    lyapunov_floor,
    margin_floors,
    modes,
    reach_time_bound,
    settle_time_bound,
    settled_level,
    target_barrier_floor,
    trap_level,
    trap_radius,
)

AMAX = (0.3, 0.4, 0.7)
VMAX = (1.5, 0.7, 1.2, 0.9, 0.6, 1.3)
XI = (0.03, 0.05, 0.02)
GAMMA = (0.01, 0.02, 0.03, 0.015, 0.025, 0.005)
DELTA = (0.7, 1.1, 3.0, 0.4, 0.9, 2.5)
EPS, ARM, RADIUS, TAU = 0.3, 0.15, 0.8, (1.0, -2.0, 3.0)
P = lb.make_params(
    l=ARM, angle_max=AMAX, vel_max=VMAX, tau=TAU, radius=RADIUS, xi=XI, gamma=GAMMA, delta=DELTA, eps=EPS
)
X0 = np.array([4.0, -6.0, 9.0, 0.1, -0.2, 0.3, 0.5, -0.3, 0.6, 0.2, -0.1, 0.4])

S12 = F(1, 10**12)  # ROUNDING_SLACK
TINY = F(1, 10**14)  # float64 rounding of a few dozen operations, with room


def fr(v):
    return F(float(v))


def _lower(got, exact, k=20):
    """A certified lower bound: at least one slack below the exact value, at most k slacks."""
    g, e = fr(got), F(exact)
    assert e * (1 - k * S12) <= g <= e * (1 - S12 + TINY), (float(g), float(e), float(g / e - 1) if e else None)


def _upper(got, exact, k=20):
    """A certified upper bound: at least one slack above the exact value, at most k slacks."""
    g, e = fr(got), F(exact)
    assert e * (1 + S12 - TINY) <= g <= e * (1 + k * S12), (float(g), float(e), float(g / e - 1) if e else None)


# ---- exact values (docs/certificates.md, "Ingredients" and "The certificates") -----------------------


def b_min():
    """B_min = Σ 2ξ_s/amax_s² + Σ 2γ_d/vmax_d²."""
    return sum(2 * fr(x) / fr(a) ** 2 for x, a in zip(XI, AMAX, strict=True)) + sum(
        2 * fr(g) / fr(v) ** 2 for g, v in zip(GAMMA, VMAX, strict=True)
    )


def rate():
    """R = Σ δ_i vmax_i²."""
    return sum(fr(d) * fr(v) ** 2 for d, v in zip(DELTA, VMAX, strict=True))


def eps2():
    return fr(EPS) ** 2


def settled_exact(r=RADIUS, s=0.05, w=0.05, f=0.5):
    """L_Σ = V1max + V2max + V3max + Gmax·Bmax over the settled set (docs/certificates.md)."""
    r, s, w, f = fr(r), fr(s), fr(w), fr(f)
    alpha = [f * fr(a) for a in AMAX]
    vel = [s] * 3 + [w] * 3
    S = [(fr(a) - al) * (fr(a) + al) / 2 for a, al in zip(AMAX, alpha, strict=True)]
    D = [(fr(v) - u) * (fr(v) + u) / 2 for v, u in zip(VMAX, vel, strict=True)]
    B = sum(fr(x) / m for x, m in zip(XI, S, strict=True)) + sum(fr(g) / m for g, m in zip(GAMMA, D, strict=True))
    V1 = r**2 / 2
    arm1 = r + fr(ARM) * min(alpha[1] + alpha[2], F(2))  # e1 is moved by θ and ψ
    arm2 = r + fr(ARM) * min(alpha[0] + alpha[2], F(2))  # e2 by φ and ψ
    V2 = (arm1**2 + arm2**2) / 2
    V3 = sum(u**2 for u in vel) / 2
    return V1 + V2 + V3 + (V1 + eps2()) * B


# ---- barrier_floor, lyapunov_floor, dissipation_rate_bound ------------------------------------------


def test_barrier_floor_is_the_exact_sum_rounded_down():
    """Catches a barrier floor with a wrong term, or rounded up past its exact value.

    barrier_floor 1–15: every term (2ξ/amax², 2γ/vmax²) and the downward rounding."""
    _lower(barrier_floor(P), b_min(), k=4)


def test_lyapunov_floor_is_eps_squared_times_the_rounded_barrier_floor_rounded_down():
    """Catches a Lyapunov floor other than ε²·B_min, or rounded up.

    lyapunov_floor 1 (÷ (1 − 1e-12): the floor of a floor, so exact to rounding), 2–5."""
    _lower(lyapunov_floor(P), eps2() * b_min(), k=4)
    # its own slack on top of B_min's: two slacks below the exact ε²·B_min
    assert fr(lyapunov_floor(P)) <= eps2() * b_min() * (1 - 2 * S12 + TINY)


def test_dissipation_rate_bound_is_sum_delta_vmax_squared_rounded_up():
    """Catches a dissipation rate bound other than Σ δ·vmax², or rounded down below its exact value.

    dissipation_rate_bound 1–5."""
    _upper(dissipation_rate_bound(P), rate(), k=4)


# ---- lyapunov_band -------------------------------------------------------------------------------------


def test_lyapunov_band_lower_edge_is_L0_minus_R_t_and_upper_edge_is_L0():
    """Catches a band edge other than max(L_inf, L0 − R·t) below or L0 above, or not broadcast over t.

    lyapunov_band 1–16: max(L_inf, L0 − R·t) below, L0 above, broadcast over t."""
    L0 = 100.0
    t = np.array([0.0, 1.5, 4.0])
    low, high = lyapunov_band(L0, t, P)
    assert np.shape(low) == (3,) and np.shape(high) == (3,)
    assert np.all(np.asarray(high) == L0)
    for lo, ti in zip(np.asarray(low), t, strict=True):
        _lower(lo, fr(L0) - rate() * fr(ti), k=10)
    # long after: the floor ε²·B_min (attained at x_e) is the bound
    low, high = lyapunov_band(L0, 1e6, P)
    assert float(low) == float(lyapunov_floor(P)) and float(high) == L0 and np.shape(low) == ()
    _lower(low, eps2() * b_min(), k=4)


# ---- trap_level, trap_radius -------------------------------------------------------------------------


def test_trap_level_is_eps2_B_plus_one_plus_B_r2_over_two_rounded_down():
    """Catches a trap level with a wrong term, or rounded up.

    trap_level 1–15: ε²·B_min + (1 + B_min)·r²/2; 3 (÷ (1 − 1e-12)) shows because B_min ≈ 1.7
    moves the exact value by less than the final slack."""
    for r in (RADIUS, 2.5):
        _lower(trap_level(r, P), eps2() * b_min() + (1 + b_min()) * fr(r) ** 2 / 2, k=6)
    np.testing.assert_array_equal(np.shape(trap_level(jnp.array([0.5, 3.0]), P)), (2,))


def test_trap_radius_is_the_root_of_the_trap_level_rounded_up():
    """Catches a trap radius that is not the inverse of the trap level, is rounded down, or is not 0 at and below the
    floor.

    trap_radius 1–19: sqrt(2·(c − ε²B_min)/(1 + B_min)), larger by at least one slack; the
    inverse of trap_level; 0 at and below the floor (max(·, 0), not max(·, 1))."""
    for c in (5.0, 154.0):
        got = fr(trap_radius(c, P))
        exact2 = 2 * (fr(c) - eps2() * b_min()) / (1 + b_min())
        assert exact2 * (1 + S12 - TINY) ** 2 <= got**2 <= exact2 * (1 + 10 * S12) ** 2
    # the two certificates are each other's inverse, both rounded to the safe side
    assert float(trap_radius(trap_level(2.5, P), P)) <= 2.5 * (1 + 1e-11)
    assert float(trap_radius(trap_level(2.5, P), P)) >= 2.5 * (1 - 1e-11)
    assert float(trap_radius(float(eps2() * b_min()) * 0.5, P)) == 0.0
    assert float(trap_radius(0.0, P)) == 0.0


# ---- margin_floors ----------------------------------------------------------------------------------


def test_margin_floors_are_the_sharpened_eqs_34_35_rounded_down():
    """Catches margin floors with a wrong term, or rounded up.

    margin_floors 1, 2, 5–29: S_s ≥ ξ_s/(c/ε² − B_min + 2ξ_s/amax_s²), D_d likewise with γ_d, vmax_d.
    c = 50·ε²·B_min so that the slack of c·(1 + 1e-12)/ε² dominates the one of B_min."""
    c = float(50 * eps2() * b_min())
    S, D = margin_floors(c, P)
    assert np.shape(S) == (3,) and np.shape(D) == (6,)
    top = fr(c) / eps2() - b_min()
    for got, x, a in zip(np.asarray(S), XI, AMAX, strict=True):
        _lower(got, fr(x) / (top + 2 * fr(x) / fr(a) ** 2), k=10)
    for got, g, v in zip(np.asarray(D), GAMMA, VMAX, strict=True):
        _lower(got, fr(g) / (top + 2 * fr(g) / fr(v) ** 2), k=10)


def test_margin_floors_at_the_floor_are_the_half_squared_bounds():
    """Catches margin floors above the values ½amax², ½vmax² attained at the floor of L (or far below them).

    At c = inf L = ε²·B_min (x_e: zero angles and velocities) S_s = ½amax_s², D_d = ½vmax_d² are
    attained, so the floors may not exceed them (and are close to them)."""
    S, D = margin_floors(lyapunov_floor(P), P)
    half_a2 = np.asarray(AMAX) ** 2 / 2
    half_v2 = np.asarray(VMAX) ** 2 / 2
    assert np.all(np.asarray(S) <= half_a2) and np.all(np.asarray(S) >= half_a2 * (1 - 1e-9))
    assert np.all(np.asarray(D) <= half_v2) and np.all(np.asarray(D) >= half_v2 * (1 - 1e-9))


# ---- settled_level -------------------------------------------------------------------------------------


def test_settled_level_matches_the_term_by_term_bound():
    """Catches a settled level with a wrong tolerance, term or rounding direction.

    settled_level: the default tolerances (1–3), radius/speed/rate/angle used (4–23), every term
    (S, D, B, V1, arms, V2, V3, level: 35–102) and the upward rounding."""
    _upper(settled_level(P), settled_exact(), k=4)  # defaults 0.05 m/s, 0.05 rad/s, 0.5·amax, r_τ
    _upper(
        settled_level(P, radius=1.7, speed_tol=0.11, rate_tol=0.07, angle_tol_frac=0.3),
        settled_exact(1.7, 0.11, 0.07, 0.3),
        k=4,
    )
    _upper(
        settled_level(P, radius=0.0, speed_tol=0.0, rate_tol=0.0, angle_tol_frac=0.0),
        settled_exact(0.0, 0.0, 0.0, 0.0),
        k=4,
    )


def test_settled_level_caps_each_arm_deviation_at_two():
    """Catches an arm deviation |R e_k − e_k| capped at other than 2.

    |R e_k − e_k| ≤ 2 (settled_level arm1/arm2 cap 2.0 → 3.0): angle bounds near π/2 at 0.9 of them."""
    amax = (1.5, 1.45, 1.55)
    p = lb.make_params(
        l=ARM, angle_max=amax, vel_max=VMAX, tau=TAU, radius=RADIUS, xi=XI, gamma=GAMMA, delta=DELTA, eps=EPS
    )
    f = fr(0.9)
    alpha = [f * fr(a) for a in amax]
    assert alpha[1] + alpha[2] > 2 and alpha[0] + alpha[2] > 2
    r, s = fr(RADIUS), fr(0.05)
    S = [(fr(a) - al) * (fr(a) + al) / 2 for a, al in zip(amax, alpha, strict=True)]
    D = [(fr(v) - s) * (fr(v) + s) / 2 for v in VMAX]
    B = sum(fr(x) / m for x, m in zip(XI, S, strict=True)) + sum(fr(g) / m for g, m in zip(GAMMA, D, strict=True))
    V2 = (r + 2 * fr(ARM)) ** 2  # both arms capped: ½·2·(r + 2l)²
    exact = r**2 / 2 + V2 + 6 * s**2 / 2 + (r**2 / 2 + eps2()) * B
    _upper(settled_level(p, angle_tol_frac=0.9), exact, k=4)


@pytest.mark.parametrize(
    "tol",
    [
        dict(speed_tol=0.7),  # = wmax: the speed box reaches the boundary of D(L)
        dict(speed_tol=2.0),
        dict(rate_tol=0.6),  # = pmax, the smallest rate bound
        dict(angle_tol_frac=1.0),
        dict(angle_tol_frac=1.5),  # S_s < 0: the guard on S, not only on the tolerance (109)
    ],
)
def test_settled_level_is_inf_when_the_settled_set_leaves_D(tol):
    """Catches a finite settled level where the settled set leaves D(L).

    Σ not inside D(L): no bound (inf), whatever the other tolerances."""
    assert float(settled_level(P, **tol)) == math.inf


def test_settled_level_just_inside_D_is_finite():
    """Catches a settled level refused (inf) or miscomputed just inside D(L).

    Tolerances just below the bounds (0.99·min vmax, angle fraction 0.99): finite and as
    computed by hand (the conditions are strict inequalities on the tolerances only)."""
    tol = dict(speed_tol=0.69, rate_tol=0.59, angle_tol_frac=0.99)
    _upper(settled_level(P, **tol), settled_exact(RADIUS, 0.69, 0.59, 0.99), k=4)


# ---- settle_time_bound ---------------------------------------------------------------------------------


def test_settle_time_bound_is_the_band_gap_over_the_rate():
    """Catches a settle-time bound other than (L0 − L_Σ)/R, or rounded up.

    settle_time_bound: (L0 − L_Σ)/R from the rounded-up L_Σ and R, rounded down (1–23); 3
    (L0 ÷ (1 − 1e-12)) passes a plain window, so the near edge is the documented ingredients'."""
    for L0 in (154.0, 40.0):
        got = fr(settle_time_bound(L0, P))
        ls, R = settled_exact() * (1 + S12), rate() * (1 + S12)
        assert got <= (fr(L0) - ls) / R * (1 - S12 + TINY)
        assert got >= (fr(L0) - settled_exact()) / rate() * (1 - 20 * S12)
    tol = dict(radius=1.7, speed_tol=0.11, rate_tol=0.07, angle_tol_frac=0.3)
    got = fr(settle_time_bound(154.0, P, **tol))
    assert got <= (fr(154.0) - settled_exact(1.7, 0.11, 0.07, 0.3) * (1 + S12)) / (rate() * (1 + S12)) * (
        1 - S12 + TINY
    )
    assert got >= (fr(154.0) - settled_exact(1.7, 0.11, 0.07, 0.3)) / rate() * (1 - 20 * S12)


def test_settle_time_bound_is_zero_at_or_below_the_settled_level_and_without_a_bound():
    """Catches a nonzero settle-time bound from at or below L_Σ, or inf where there is no L_Σ.

    A start already at or below L_Σ rules out nothing (max(·, 0), not max(·, 1)); with no L_Σ
    (Σ leaves D(L)) there is no bound either: 0, never inf (settle_time_bound 5–23)."""
    assert float(settle_time_bound(1.0, P)) == 0.0
    assert float(settle_time_bound(float(settled_exact()), P)) == 0.0
    assert float(settle_time_bound(154.0, P, speed_tol=2.0)) == 0.0
    assert float(settle_time_bound(1e9, P, angle_tol_frac=1.0)) == 0.0


# ---- reach_time_bound --------------------------------------------------------------------------------


def _reach_exact(e, r=RADIUS):
    e = [abs(fr(v)) for v in e]
    vm = [fr(v) for v in VMAX[:3]]
    per_axis = max((ei - fr(r)) / v for ei, v in zip(e, vm, strict=True))
    # (|e| − r)/|vm| vs the per-axis bound: compare without square roots when deciding
    return per_axis, e, vm


def test_reach_time_bound_per_axis_dominates():
    """Catches a per-axis reach-time bound with the wrong axis, sign, radius or velocity bound.

    reach_time_bound 1–37 (per axis): max_i (|e_i| − r)/vmax_i, e from |x0 − τ| (signs mixed)."""
    e = np.array([3.0, -4.0, 6.0])
    x0 = np.r_[np.asarray(TAU) + e, np.zeros(9)]
    per_axis, _, _ = _reach_exact(e)
    assert per_axis == (4 - fr(RADIUS)) / fr(0.7)
    _lower(reach_time_bound(x0, P), per_axis, k=2)
    _lower(reach_time_bound(x0, P, radius=1.9), _reach_exact(e, 1.9)[0], k=2)


def test_reach_time_bound_euclidean_dominates():
    """Catches a reach-time bound without its Euclidean-distance term.

    reach_time_bound (distance): e ∝ (vmax, wmax, umax), so (|e| − r)/|vmax_{1:3}| = 4 − r/|vmax|
    beats every axis' 4 − r/vmax_i."""
    e = -4.0 * np.asarray(VMAX[:3])
    x0 = np.r_[np.asarray(TAU) + e, np.zeros(9)]
    norm_vm = math.sqrt(sum(v * v for v in VMAX[:3]))
    exact = 4.0 - RADIUS / norm_vm
    got = float(reach_time_bound(x0, P))
    assert exact * (1 - 1e-11) <= got <= exact * (1 - 0.9e-12)
    assert got > float(_reach_exact(e)[0]) + 0.1
    exact = 4.0 - 2.2 / norm_vm
    got = float(reach_time_bound(x0, P, radius=2.2))
    assert exact * (1 - 1e-11) <= got <= exact * (1 - 0.9e-12)


def test_reach_time_bound_is_zero_inside_the_radius():
    """Catches a nonzero reach-time bound from inside the sphere.

    max(·, 0), not max(·, 1): from inside the sphere the centre can be there at once."""
    x0 = np.r_[np.asarray(TAU) + np.array([0.3, -0.2, 0.1]), np.zeros(9)]
    assert float(reach_time_bound(x0, P)) == 0.0
    x0 = np.r_[np.asarray(TAU) + np.array([1.0, 0.0, 0.0]), np.zeros(9)]  # outside r_τ, inside 1.2 m
    assert float(reach_time_bound(x0, P, radius=1.2)) == 0.0
    assert float(reach_time_bound(x0, P)) > 0.0


# ---- target_barrier_floor -----------------------------------------------------------------------------


def _vmax_exact(r):
    """V ≤ r²/2 + (r + 2l)² + ½Σ vmax² inside the sphere of radius r."""
    r = fr(r)
    return r**2 / 2 + (r + 2 * fr(ARM)) ** 2 + sum(fr(v) ** 2 for v in VMAX) / 2


def _check_tbf(L0, t, r=None):
    rr = RADIUS if r is None else r
    got = fr(target_barrier_floor(L0, t, P) if r is None else target_barrier_floor(L0, t, P, radius=r))
    G = fr(rr) ** 2 / 2 + eps2()
    # near edge: the documented ingredients (band L0 − R↑t, V_max↑, G_max↑), the result rounded down
    near = (fr(L0) - rate() * (1 + S12) * fr(t) - _vmax_exact(rr) * (1 + S12)) / (G * (1 + S12)) * (1 - S12 + TINY)
    exact = (fr(L0) - rate() * fr(t) - _vmax_exact(rr)) / G
    assert exact * (1 - 40 * S12) <= got <= near, (float(got), float(exact))


def test_target_barrier_floor_is_the_band_minus_V_max_over_G_max():
    """Catches a target barrier floor with a wrong term, or rounded up.

    target_barrier_floor 1–47: B ≥ (L0 − R t − V_max)/G_max. Two starts: L0 ≈ 1.5·V_max (the
    slack of V_max shows: vmax ÷ (1 + 1e-12)) and L0 ≫ V_max (the slack of G_max shows)."""
    assert 5.0 < float(_vmax_exact(RADIUS)) < 5.1
    _check_tbf(7.5, 0.0)
    _check_tbf(7.5, 0.1)
    _check_tbf(1000.0, 0.0)
    _check_tbf(1000.0, 20.0)
    _check_tbf(1000.0, 20.0, r=1.9)


def test_target_barrier_floor_is_zero_when_the_band_allows_V_max():
    """Catches a nonzero target barrier floor once L0 − R·t ≤ V_max.

    max(·, 0), not max(·, 1): once L0 − R t ≤ V_max nothing is claimed."""
    assert float(target_barrier_floor(5.0, 0.0, P)) == 0.0
    assert float(target_barrier_floor(1000.0, 100.0, P)) == 0.0
    assert float(target_barrier_floor(5.7, 0.0, P, radius=1.9)) == 0.0  # V_max(1.9) ≈ 11.4 > 5.7 > V_max(0.8)
    assert float(target_barrier_floor(5.7, 0.0, P)) > 0.0


# ---- certificate / certify -----------------------------------------------------------------------------


def _L0(x):
    return fr(lb.paper.lyapunov(jnp.asarray(x), P))


def _check_fields(c, x0, t1=None, r=RADIUS, tol=None):
    tol = tol or {}
    L0 = _L0(x0)
    assert fr(c.L0) == L0
    _lower(c.L_floor, eps2() * b_min(), k=4)
    _lower(c.barrier_floor, b_min(), k=4)
    _upper(c.rate_bound, rate(), k=4)
    got = fr(c.trap_radius) ** 2
    exact2 = 2 * (L0 - eps2() * b_min()) / (1 + b_min())
    assert exact2 * (1 + S12 - TINY) ** 2 <= got <= exact2 * (1 + 10 * S12) ** 2
    _lower(c.trap_level, eps2() * b_min() + (1 + b_min()) * fr(r) ** 2 / 2, k=6)
    top = L0 / eps2() - b_min()
    for got, x, a in zip(np.asarray(c.min_S), XI, AMAX, strict=True):
        _lower(got, fr(x) / (top + 2 * fr(x) / fr(a) ** 2), k=10)
    for got, g, v in zip(np.asarray(c.min_D), GAMMA, VMAX, strict=True):
        _lower(got, fr(g) / (top + 2 * fr(g) / fr(v) ** 2), k=10)
    ls = settled_exact(r, tol.get("speed_tol", 0.05), tol.get("rate_tol", 0.05), tol.get("angle_tol_frac", 0.5))
    _upper(c.settled_level, ls, k=4)
    _lower(c.settle_time_bound, (L0 - ls) / rate(), k=20)
    per_axis, _, _ = _reach_exact(np.asarray(x0)[:3] - np.asarray(TAU), r)
    _lower(c.reach_time_bound, per_axis, k=2)  # X0: per axis dominates
    if t1 is None:
        assert np.isnan(c.L_lower_t1) and np.isnan(c.target_barrier_floor_t1) and np.isnan(c.t1)
        assert not bool(c.cannot_settle_by_t1)
    else:
        assert float(c.t1) == t1
        _lower(c.L_lower_t1, L0 - rate() * fr(t1), k=10)
        G = fr(r) ** 2 / 2 + eps2()
        _lower(c.target_barrier_floor_t1, (L0 - rate() * fr(t1) - _vmax_exact(r)) / G, k=40)


def test_certify_fields_are_the_documented_bounds():
    """Catches a Certificate field other than its documented bound, or computed with the wrong tolerances or horizon.

    certificate 1–124 / certify 1–65: every field of the Certificate, with and without t1, with
    the default tolerances and with other ones (the radius reaches the trap level, the reach time
    and the barrier floor; the rest reach L_Σ and the settle time)."""
    _check_fields(lb.certify(X0, P), X0)
    _check_fields(lb.certify(X0, P, t1=2.0), X0, t1=2.0)
    tol = dict(radius=1.9, speed_tol=0.11, rate_tol=0.07, angle_tol_frac=0.3)
    _check_fields(lb.certify(X0, P, t1=3.0, **tol), X0, t1=3.0, r=1.9, tol=tol)
    # the pure core with the documented default t1 (NaN: no horizon)
    _check_fields(Certificate(*(np.asarray(a) for a in certificate(jnp.asarray(X0), P, **DEFAULT_TOLERANCES))), X0)


def test_certify_cannot_settle_by_t1_is_strict_and_needs_t1():
    """Catches cannot_settle_by_t1 with >= for >, or True without a t1.

    cannot_settle_by_t1 = settle_time_bound > t1: False at t1 equal to the bound (> not ≥),
    True just below it, False without t1 (has_t1 & …, not |)."""
    bound = float(lb.certify(X0, P).settle_time_bound)
    assert bound > 10
    assert not bool(lb.certify(X0, P, t1=bound).cannot_settle_by_t1)
    assert bool(lb.certify(X0, P, t1=bound * (1 - 1e-9)).cannot_settle_by_t1)
    assert not bool(lb.certify(X0, P, t1=2 * bound).cannot_settle_by_t1)
    assert bool(lb.certify(X0, P, t1=0).cannot_settle_by_t1)  # t1 = 0 is a horizon (0 is not "none")


def test_certify_of_a_batch_is_the_certificate_of_each_state():
    """Catches a batch certificate whose rows differ from each state's own certificate, or fields returned as other than
    numpy arrays."""
    x1 = X0.copy()
    x1[:3] = np.asarray(TAU) + np.array([0.2, -0.1, 0.3])
    batch = lb.certify(np.stack([X0, x1]), P, t1=1.5)
    one, two = lb.certify(X0, P, t1=1.5), lb.certify(x1, P, t1=1.5)
    for name in Certificate._fields:
        got = np.asarray(getattr(batch, name))
        assert got.shape[0] == 2, name
        np.testing.assert_array_equal(got[0], np.asarray(getattr(one, name)), err_msg=name)
        np.testing.assert_array_equal(got[1], np.asarray(getattr(two, name)), err_msg=name)
    assert float(batch.reach_time_bound[1]) == 0.0 and float(batch.reach_time_bound[0]) > 4
    assert all(isinstance(a, np.ndarray) for a in batch) and all(isinstance(a, np.ndarray) for a in one)


def test_certify_accepts_the_edges_of_its_inputs():
    """Catches valid edge inputs refused: zero or integer tolerances, t1 = 0 or 0.5, angle_tol_frac just below 1.

    Zero tolerances, integer tolerances, t1 = 0 and t1 = 0.5 are valid (v < 0, not ≤ 0 or < 1;
    t1 < 0, not ≤ 0 or < 1); angle_tol_frac just below 1 is valid."""
    c = lb.certify(X0, P, t1=0.5, radius=2, speed_tol=0, rate_tol=0.5, angle_tol_frac=0.99)
    assert float(c.t1) == 0.5
    _lower(c.trap_level, eps2() * b_min() + (1 + b_min()) * 2, k=6)
    _upper(c.settled_level, settled_exact(2.0, 0.0, 0.5, 0.99), k=4)
    assert float(lb.certify(X0, P, t1=0).t1) == 0.0
    assert float(lb.certify(X0, P, t1=0.0, radius=0.0).trap_level) > 0


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        (dict(speed=0.1), r"unknown tolerance 'speed'; valid: radius, speed_tol, rate_tol, angle_tol_frac$"),
        (dict(radius=True), r"radius must be a finite number >= 0, got True"),
        (dict(rate_tol="0.1"), r"rate_tol must be a finite number >= 0, got '0.1'"),
        (dict(speed_tol=math.inf), r"speed_tol must be a finite number >= 0, got inf"),
        (dict(speed_tol=math.nan), r"speed_tol must be a finite number >= 0, got nan"),
        (dict(radius=-0.5), r"radius must be a finite number >= 0, got -0.5"),
        (dict(angle_tol_frac=1.5), r"angle_tol_frac must be < 1 \(a fraction of each angle bound\), got 1.5"),
        (dict(angle_tol_frac=1), r"angle_tol_frac must be < 1 \(a fraction of each angle bound\), got 1.0"),
        (dict(t1=-1.0), r"t1 must be a finite time >= 0, got -1.0"),
        (dict(t1=True), r"t1 must be a finite time >= 0, got True"),
        (dict(t1=math.inf), r"t1 must be a finite time >= 0, got inf"),
        (dict(t1=-0.5), r"t1 must be a finite time >= 0, got -0.5"),
    ],
)
def test_certify_refuses_bad_input_with_its_message(kw, msg):
    """Catches a bad tolerance or horizon accepted, or refused with another message."""
    with pytest.raises(ValueError, match=msg):
        lb.certify(X0, P, **kw)


def test_certify_validates_params_and_state():
    """Catches certify accepting invalid parameters or a state outside D(L)."""
    bad = P._replace(gains=P.gains._replace(eps=jnp.asarray(-1.0)))
    with pytest.raises(ValueError):
        lb.certify(X0, bad)
    outside = X0.copy()
    outside[6] = 2.0  # v > vmax = 1.5
    with pytest.raises(ValueError, match="outside D"):
        lb.certify(outside, P)


# ---- Certificate repr / as_dict, certificate_report ------------------------------------------------


def _hand_cert(t1=math.nan, cannot=False, L0=1234.5678):
    a = lambda v: np.asarray(v, dtype=float)
    return Certificate(
        L0=a(L0),
        L_floor=a(0.015),
        barrier_floor=a(1.6873),
        rate_bound=a(11.307),
        L_lower_t1=a(math.nan if math.isnan(t1) else 1100.25),
        trap_radius=a(10.70854),
        trap_level=a(1.0118),
        min_S=a([3e-5, 1.7e-5, 2.5e-5]),
        min_D=a([6e-6, 1.1e-5, 1.7e-5, 8e-6, 1.4e-5, 2.9e-6]),
        settled_level=a(1.97986),
        settle_time_bound=a(13.4654),
        reach_time_bound=a(4.5714),
        cannot_settle_by_t1=np.asarray(cannot),
        target_barrier_floor_t1=a(math.nan if math.isnan(t1) else 308.7066),
        t1=a(t1),
    )


def test_certificate_repr_text():
    """Catches a Certificate repr with a number misplaced or misformatted, or the t1 tail shown without t1.

    Certificate.__repr__ 1–25: every number in its place, the t1 tail only with t1."""
    assert repr(_hand_cert()) == (
        "Certificate(L0=1235, rate<=11.31/s, trap radius=10.71 m, settled-set L<=1.98, "
        "settle time>=13.47 s, reach time>=4.571 s)"
    )
    assert repr(_hand_cert(t1=2.0, cannot=True)) == (
        "Certificate(L0=1235, rate<=11.31/s, trap radius=10.71 m, settled-set L<=1.98, "
        "settle time>=13.47 s, reach time>=4.571 s, L(t1=2) >= 1100, cannot settle by t1: True)"
    )
    assert repr(_hand_cert(t1=2.5, cannot=False)).endswith("L(t1=2.5) >= 1100, cannot settle by t1: False)")
    batch = Certificate(
        *(
            np.stack([np.asarray(v), np.asarray(w)])
            for v, w in zip(_hand_cert(L0=3.25), _hand_cert(L0=1.5), strict=True)
        )
    )
    assert repr(batch) == "Certificate(batch of 2; L0 in [1.5, 3.25])"
    three = Certificate(*(np.stack([np.asarray(v)] * 3) for v in _hand_cert()))
    assert repr(three).startswith("Certificate(batch of 3; ")


def test_certificate_as_dict():
    """Catches as_dict with its fields out of order, NaN where None is documented, or arrays left unconverted."""
    d = _hand_cert().as_dict()
    assert list(d) == list(Certificate._fields)
    assert d["L0"] == 1234.5678 and d["L_lower_t1"] is None and d["t1"] is None
    assert d["min_D"] == [6e-6, 1.1e-5, 1.7e-5, 8e-6, 1.4e-5, 2.9e-6] and d["cannot_settle_by_t1"] is False


def _hand_modes():
    return Modes(
        eigenvalues=np.array([-0.005 + 25.88j, -0.016 + 0j, -1.5 - 0.25j]),
        channel=("x", "yaw", "z"),
        damping_ratio=np.array([1.9e-4, 1.0, 0.98639]),
        natural_frequency=np.array([25.88, 0.016, 1.5207]),
        time_constant=np.array([200.0, 62.5, math.inf]),
    )


def test_certificate_report_text():
    """Catches a report line or number missing or wrong, a wrong t1 line or verdict, or the modes left out.

    certificate_report 1–44: each line and number, the t1 line and its verdict, the modes."""
    head = [
        "  L(x0) = 1234.57; L >= 0.015 on D(L); -dL/dt < R = 11.307 /s",
        "  trap: |position - target| <= 10.7085 m for all t >= 0; L <= 1.0118 would trap it within r_tau",
        "  margins never below: S >= 1.7e-05, D >= 2.9e-06",
        "  settled set (r_tau, 0.05 m/s, 0.05 rad/s, half the angle bounds): L <= 1.97986",
        "  no trajectory settles before t = 13.4654 s; none is within r_tau before t = 4.5714 s",
    ]
    assert certificate_report(_hand_cert()) == "\n".join(head)
    t1_line = (
        "  at t1 = 2 s: L >= 1100.25, so the vehicle {} at t1; inside the target sphere the barrier sum "
        "is >= 308.707 (some velocity or angle near its bound)"
    )
    assert certificate_report(_hand_cert(t1=2.0, cannot=True)) == "\n".join(
        [*head, t1_line.format("CANNOT be settled")]
    )
    assert certificate_report(_hand_cert(t1=2.0, cannot=False)) == "\n".join([*head, t1_line.format("may be settled")])
    modes_lines = [
        "  linear modes at the target (slowest first):",
        "    x     lambda = -0.005+25.88j, damping 0.00019, time constant 200 s",
        "    yaw   lambda = -0.016+0j, damping 1, time constant 62.5 s",
        "    z     lambda = -1.5-0.25j, damping 0.986, time constant inf s",
    ]
    assert certificate_report(_hand_cert(), _hand_modes()) == "\n".join(head + modes_lines)
    short = _hand_modes()._replace(damping_ratio=np.array([1.0, 1.0]))
    with pytest.raises(ValueError):
        certificate_report(_hand_cert(), short)  # zip(strict=True): a mode without its damping ratio


# ---- Modes repr / as_dict, _match_channels, modes, equilibrium -----------------------------------------


def test_modes_repr_and_as_dict():
    """Catches a Modes repr or as_dict with an entry missing, misplaced or misformatted.

    Modes.__repr__ 1–11, Modes.as_dict 1–16."""
    md = _hand_modes()
    assert repr(md) == (
        "Modes(slowest first)\n"
        "  x     λ=-0.005+25.88j  ζ=0.00019  τ=200 s\n"
        "  yaw   λ=-0.016+0j  ζ=1  τ=62.5 s\n"
        "  z     λ=-1.5-0.25j  ζ=0.986  τ=inf s"
    )
    with pytest.raises(ValueError):
        repr(md._replace(channel=("x", "yaw")))
    assert md.as_dict() == {
        "eigenvalues": [[-0.005, 25.88], [-0.016, 0.0], [-1.5, -0.25]],
        "channel": ["x", "yaw", "z"],
        "damping_ratio": [1.9e-4, 1.0, 0.98639],
        "natural_frequency": [25.88, 0.016, 1.5207],
        "time_constant": [200.0, 62.5, None],
    }


def _block_jacobian(blocks, couple=0.0):
    """A 12×12 matrix whose channel k has the 2×2 block ((0, 1), (−a_k, −b_k)) on rows/columns (k, k + 6)."""
    J = np.zeros((12, 12))
    for k, (a, b) in enumerate(blocks):
        J[k, k + 6] = 1.0
        J[k + 6, k] = -a
        J[k + 6, k + 6] = -b
    J[6, 5] = J[11, 0] = couple
    return J


def test_match_channels_names_each_eigenvalue_after_its_block():
    """Catches an eigenvalue named after another than its nearest unused block eigenvalue, or identical blocks not given
    two modes each.

    _match_channels 1–28: the (k, k + 6) block, nearest unused block eigenvalue, greedy; two
    identical blocks (x and y) still get two modes each."""
    blocks = [(4.0, 0.1), (4.0, 0.1), (9.0, 5.0), (0.04, 0.5), (0.09, 2.0), (0.25, 7.0)]
    J = _block_jacobian(blocks, couple=1e-3)
    lam = np.linalg.eigvals(J)
    ch = _match_channels(J, lam)
    # each eigenvalue against the hand roots of λ² + b λ + a of the block it is named after
    for i, k in enumerate(ch):
        a, b = blocks[k]
        assert min(abs(lam[i] - r) for r in np.roots([1.0, b, a])) < 1e-2, (i, k)
    assert sorted(ch) == sorted(list(range(6)) * 2)
    # a permutation of the eigenvalues permutes the names
    perm = np.argsort(lam.real + 1e-3 * lam.imag)
    ch2 = _match_channels(J, lam[perm])
    assert sorted(ch2) == sorted(ch)
    assert [blocks[k] for k in ch2] == [blocks[ch[i]] for i in perm]


def test_match_channels_of_uncoupled_blocks_is_exact():
    """Catches an eigenvalue of an uncoupled block named after another block.

    Without couplings each eigenvalue is one of its block's; roll (k = 3) is named roll, not x."""
    blocks = [(4.0, 0.1), (1.0, 3.0), (9.0, 5.0), (0.04, 0.5), (0.09, 2.0), (0.25, 7.0)]
    J = _block_jacobian(blocks)
    lam = np.array([r for a, b in reversed(blocks) for r in np.roots([1.0, b, a])])
    assert _match_channels(J, lam) == [k for k in reversed(range(6)) for _ in range(2)]


def test_equilibrium_is_the_target_at_rest():
    """Catches an equilibrium other than (τ, 0 × 9), or of another shape.

    equilibrium 1–3: (τ, 0 × 9), shape (12,)."""
    np.testing.assert_array_equal(np.asarray(equilibrium(P)), np.r_[TAU, np.zeros(9)])


@pytest.fixture(scope="module")
def modes_P():
    return modes(P)


def test_modes_are_sorted_slowest_first_with_damping_and_time_constants(modes_P):
    """Catches modes missing an eigenvalue, with a wrong damping, frequency or time constant, sorted the other way, or
    channels that are no pairing.

    modes 1–71 on P: each eigenvalue λ of the Jacobian appears once, ζ = −Re λ/|λ|, |λ|,
    τ = 1/|Re λ|, sorted by τ descending, channel names a pairing of the 12 modes."""
    md = modes_P
    lam = np.asarray(md.eigenvalues)
    assert lam.shape == (12,)
    np.testing.assert_allclose(md.natural_frequency, np.abs(lam), rtol=1e-14)
    np.testing.assert_allclose(md.damping_ratio, -lam.real / np.abs(lam), rtol=1e-14)
    np.testing.assert_allclose(md.time_constant, 1.0 / np.abs(lam.real), rtol=1e-14)
    assert list(md.time_constant) == sorted(md.time_constant, reverse=True)
    assert sorted(md.channel) == sorted(("x", "y", "z", "roll", "pitch", "yaw") * 2)
    assert isinstance(md.channel, tuple)
    # the x channel: λ² + (δ1/f4)λ + (3 + B_min)/f4 up to the O(l) couplings (docs/certificates.md)
    f4 = 1 + GAMMA[0] * EPS**2 / (VMAX[0] ** 2 / 2) ** 2
    x_roots = np.roots([1.0, DELTA[0] / f4, (3 + float(b_min())) / f4])
    got = lam[np.asarray(md.channel) == "x"]
    assert len(got) == 2
    for r in x_roots:
        assert np.min(np.abs(got - r)) < 0.05 * abs(r)


def test_certificate_horizon_is_a_float_whatever_it_is_given_as():
    """Catches an integer horizon kept an integer in the pure core's Certificate (unlike certify's).

    certificate 8, 10: the pure core casts t1 to the float dtype (an integer horizon is a time, and
    its Certificate matches certify's, which passes float(t1))."""
    c = certificate(jnp.asarray(X0), P, 3, **DEFAULT_TOLERANCES)
    assert c.t1.dtype == jnp.result_type(float) and float(c.t1) == 3.0
    ref = lb.certify(X0, P, t1=3.0)
    for name in Certificate._fields:
        got, want = np.asarray(getattr(c, name)), np.asarray(getattr(ref, name))
        assert got.dtype == want.dtype, name
        np.testing.assert_allclose(got, want, rtol=1e-14, err_msg=name)  # eager vs jit: an ulp


def test_match_channels_uses_the_distance_between_eigenvalues():
    """Catches eigenvalues matched by |λ + μ| instead of |λ − μ|.

    _match_channels 16 (|λ + μ|): block x has eigenvalues {1, −3} (λ² + 2λ − 3), block y {−1, −2};
    λ = 1 is nearest to x's own 1 (distance 0), not to y's −1 (for which |λ + μ| = 0)."""
    blocks = [(-3.0, 2.0), (2.0, 3.0), (20.0, 9.0), (0.04, 0.5), (0.09, 2.0), (0.25, 7.0)]
    J = _block_jacobian(blocks)
    lam = np.array([1.0, -3.0, -1.0, -2.0])
    lam = np.concatenate([lam, np.array([r for a, b in blocks[2:] for r in np.roots([1.0, b, a])])])
    assert _match_channels(J, lam) == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]


def test_match_channels_names_each_eigenvalue_once_when_two_blocks_are_equal():
    """Catches an eigenvalue renamed after its first match when two blocks are equal.

    _match_channels 22, 27 (an eigenvalue renamed after its first match): y and z share their
    block, so the greedy pass meets a taken block; every channel still names exactly two modes."""
    blocks = [(4.0, 0.1), (9.0, 0.3), (9.0, 0.3), (0.04, 0.5), (0.09, 2.0), (0.25, 7.0)]
    J = _block_jacobian(blocks)
    J[7, 2] = J[8, 1] = 1e-3  # y and z weakly coupled: two pairs near the shared block's −0.15 ± 2.996j
    lam = np.linalg.eigvals(J)
    ch = _match_channels(J, lam)
    assert sorted(ch) == sorted(list(range(6)) * 2)
    yz = [i for i, k in enumerate(ch) if k in (1, 2)]
    assert len(yz) == 4
    for i, k in enumerate(ch):
        a, b = blocks[k]
        assert min(abs(lam[i] - r) for r in np.roots([1.0, b, a])) < 1e-2


def test_match_channels_is_a_matching_under_strong_couplings():
    """Catches a channel naming other than exactly two eigenvalues under strong couplings.

    _match_channels 22 (``or``: an eigenvalue renamed after a taken block): with couplings of order 1
    between y/z and yaw/y the greedy pass meets taken blocks; still each block names exactly two
    eigenvalues (nearest *unused* block eigenvalue)."""
    blocks = [(4.0, 0.1), (9.0, 0.3), (2.0, 3.0), (0.04, 0.5), (0.09, 2.0), (0.25, 7.0)]
    J = _block_jacobian(blocks)
    J[7, 8], J[8, 7], J[11, 1] = 0.3, 1.0, -0.1
    ch = _match_channels(J, np.linalg.eigvals(J))
    assert sorted(ch) == sorted(list(range(6)) * 2)


def test_modes_keep_each_complex_pair_in_the_order_of_the_eigenvalue_solver(modes_P):
    """Catches an unstable sort that swaps the two modes of a complex pair.

    modes 56, 58 (argsort without kind="stable"): the two modes of a complex pair share their time
    constant; the stable sort keeps LAPACK's order (positive imaginary part first), numpy's default
    sort of 12 entries does not always (it swaps a pair for Table 2's gains on numpy 2.4)."""
    for md in (modes_P, modes(lb.scenario(2).params)):
        lam = np.asarray(md.eigenvalues)
        pairs = [i for i in range(11) if lam[i].imag != 0 and lam[i + 1] == np.conj(lam[i])]
        assert len(pairs) >= 3  # x, y, z oscillate
        for i in pairs:
            assert lam[i].imag > 0 and md.channel[i] == md.channel[i + 1]
