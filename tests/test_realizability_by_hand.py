"""The single-thrust model and the realizability numbers of lbcs_jax.realizability on hand-built states:
the commanded force, eq. (3) of the paper written out in numpy, the thrust clipped to [0, thrust_max], the
rotor speeds of eq. (4) on exact binary fractions, every metric at one state and at the edges of its flags,
and the summary over a trajectory.

The parameters have every entry distinct, so an index or a name swapped in a formula changes the number;
every expectation is computed here, never by the code under test; no integration. Each test's docstring
says first which wrong answer it catches; where it names mutants, ``mutmut show lbcs_jax.<name>`` shows that
wrong answer as a patch.
"""

import math
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from test_wrong_answers import _b3

import lbcs_jax as lb
from lbcs_jax.realizability import (
    commanded_force,
    inputs_from_rotor_speeds_squared,
    physical_accelerations_from,
    physical_closed_loop,
    physical_plant,
    physical_thrust,
    realizability,
    rotor_speeds_squared,
    summarize_realizability,
)

real_mod = sys.modules["lbcs_jax.realizability"]

# Parameters with every entry different (mass, gravity, arm, three inertias, six drags, K_F, K_M), so
# that an index or a name swapped in a formula changes the number. Binary fractions where it helps.
M, G, ARM, IX, IY, IZ = 1.5, 9.5, 0.25, 0.01, 0.02, 0.04
KAP = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
KF, KM, TMAX = 0.5, 0.25, 30.0


def _params(**kw):
    base = dict(m=M, g=G, l=ARM, Ix=IX, Iy=IY, Iz=IZ, kappa=tuple(KAP), k_F=KF, k_M=KM, thrust_max=TMAX)
    return lb.make_params(**{**base, **kw})


P = _params()


def _x(ang=(0.0, 0.0, 0.0), vel=(0.0,) * 6, pos=(1.0, -2.0, 50.0)):
    return np.concatenate([pos, ang, vel]).astype(float)


ANG = (0.2, -0.3, 0.4)
VEL = (0.3, -0.2, 0.1, 0.5, -0.7, 0.9)
ACC = np.array([1.0, 2.0, 3.0, 7.0, -8.0, 9.0])


def _f_hand(x, acc, m=M, g=G, kap=KAP):
    """The commanded force m(acc + g e3) + κ·(v, w, u), written out per axis."""
    return np.array(
        [
            m * acc[0] + kap[0] * x[6],
            m * acc[1] + kap[1] * x[7],
            m * (acc[2] + g) + kap[2] * x[8],
        ]
    )


def _trans_hand(x, thrust, m=M, g=G, kap=KAP):
    """Eq. (3)'s translational accelerations with one thrust along b3."""
    b3 = _b3(*x[3:6])
    return np.array(
        [
            thrust / m * b3[0] - kap[0] * x[6] / m,
            thrust / m * b3[1] - kap[1] * x[7] / m,
            thrust / m * b3[2] - g - kap[2] * x[8] / m,
        ]
    )


# ---- realizability: the force, the plant and the one thrust -------------------------------------


def test_commanded_force_per_axis():
    """Catches a commanded force with a wrong mass, acceleration slice, drag or velocity entry, or gravity off z.

    m·acc + κ_i·vel_i per axis, g only on z (mutants commanded_force: m, acc slice, g e3, κ, vel)."""
    x = _x(ANG, VEL)
    got = np.asarray(commanded_force(jnp.asarray(x), jnp.asarray(ACC), P))
    np.testing.assert_allclose(got, [1.5 + 0.03, 3.0 - 0.04, 1.5 * 12.5 + 0.03], rtol=1e-15)
    np.testing.assert_allclose(got, _f_hand(x, ACC), rtol=1e-15)


def test_physical_plant_is_eq3_written_out():
    """Catches a row of the single-thrust plant (eq. (3)) with a wrong angle, mass, drag, gravity, arm, inertia, index
    or block order.

    ẋ of the single-thrust model, every row by hand (mutants physical_plant: b3 angles, m, κ_i,
    g, l, Ix/Iy/Iz, the torque and rate indices, the order of the blocks)."""
    x = _x(ANG, VEL)
    thrust, tq = 12.0, np.array([0.1, -0.05, 0.02])
    got = np.asarray(physical_plant(jnp.asarray(x), jnp.asarray(thrust), jnp.asarray(tq), P))
    # numpy torques too (out-of-range indices raise there; JAX clamps them: mutant physical_plant 46)
    np.testing.assert_array_equal(np.asarray(physical_plant(jnp.asarray(x), thrust, tq, P)), got)
    q, p, r = x[9], x[10], x[11]
    rot = [
        ARM / IX * tq[0] - ARM * KAP[3] * q / IX,
        ARM / IY * tq[1] - ARM * KAP[4] * p / IY,
        tq[2] / IZ - KAP[5] * r / IZ,
    ]
    expect = np.concatenate([x[6:9], x[9:12], _trans_hand(x, thrust), rot])
    np.testing.assert_allclose(got, expect, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize(
    ("scale", "clipped"),
    [(0.25, None), (-0.5, 0.0), (2.0, TMAX)],
    ids=["inside", "downward", "over"],
)
def test_physical_accelerations_use_the_projection_clipped_to_0_tmax(scale, clipped):
    """Catches a single thrust not clipped to [0, thrust_max], or rotational rows other than the commanded ones.

    U1 = clip(f·b3, 0, thrust_max); the rotational rows are the commanded ones unchanged
    (mutants _clipped_thrust, physical_accelerations_from)."""
    x = _x(ANG, VEL)
    b3 = _b3(*ANG)
    # a commanded force along b3 of a chosen size: f·b3 = scale·TMAX
    f = scale * TMAX * b3
    acc = np.concatenate(
        [
            [(f[0] - KAP[0] * x[6]) / M, (f[1] - KAP[1] * x[7]) / M, (f[2] - KAP[2] * x[8]) / M - G],
            ACC[3:6],
        ]
    )
    u1 = scale * TMAX if clipped is None else clipped
    assert 0 < u1 < TMAX or clipped is not None
    got = np.asarray(physical_accelerations_from(jnp.asarray(x), jnp.asarray(acc), P))
    np.testing.assert_allclose(got[:3], _trans_hand(x, u1), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(got[3:], ACC[3:6])


def test_physical_thrust_and_closed_loop_use_the_commanded_accelerations(monkeypatch):
    """Catches physical_thrust / physical_closed_loop built from other than the controller's commanded accelerations.

    physical_thrust / physical_closed_loop with a made-up controller: U1 = clip(f·b3) and
    ẋ = (vel, rates, one-thrust translation, commanded rotation) (mutants physical_thrust,
    physical_closed_loop)."""
    seen = []

    def fake(x, params):
        seen.append(params)
        return jnp.asarray(ACC)

    monkeypatch.setattr(real_mod, "commanded_accelerations", fake)
    x = _x(ANG, VEL)
    u1 = float(np.clip(_f_hand(x, ACC) @ _b3(*ANG), 0.0, TMAX))
    assert 0 < u1 < TMAX
    assert float(physical_thrust(jnp.asarray(x), P)) == pytest.approx(u1, rel=1e-13)
    got = np.asarray(physical_closed_loop(jnp.asarray(x), P))
    expect = np.concatenate([x[6:12], _trans_hand(x, u1), ACC[3:6]])
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-13)
    assert all(s is P for s in seen) and len(seen) == 2
    # over the limit the thrust is thrust_max
    over = _params(thrust_max=u1 / 2)
    assert float(physical_thrust(jnp.asarray(x), over)) == u1 / 2


def test_rotor_speeds_and_eq4_on_exact_numbers():
    """Catches eq. (4) or its inverse with an index, sign or halving wrong, or K_F and K_M swapped.

    Ω² = (1, 2, 3, 4) ⇔ U = (K_F·10, K_F·(3 − 1), K_F·(2 − 4), K_M·(1 − 2 + 3 − 4)), exactly
    (K_F = 1/2, K_M = 1/4: all binary fractions) (mutants rotor_speeds_squared,
    inputs_from_rotor_speeds_squared: indices, signs, halvings, K_F ↔ K_M)."""
    w2 = np.array([1.0, 2.0, 3.0, 4.0])
    U = np.array([KF * 10, KF * 2, KF * -2, KM * -2])
    np.testing.assert_array_equal(np.asarray(inputs_from_rotor_speeds_squared(jnp.asarray(w2), P)), U)
    np.testing.assert_array_equal(np.asarray(rotor_speeds_squared(jnp.asarray(U), P)), w2)
    # another one, all four inputs non-zero and of different sizes
    w2b = np.array([8.0, 1.0, 2.0, 16.0])
    Ub = np.array([KF * 27, KF * (2 - 8), KF * (1 - 16), KM * (8 - 1 + 2 - 16)])
    np.testing.assert_array_equal(np.asarray(inputs_from_rotor_speeds_squared(jnp.asarray(w2b), P)), Ub)
    # numpy Ω² (an index past the end raises there, JAX clamps it: mutants inputs_from_… 12, 20)
    np.testing.assert_array_equal(np.asarray(inputs_from_rotor_speeds_squared(w2b, P)), Ub)
    np.testing.assert_array_equal(np.asarray(rotor_speeds_squared(Ub, P)), w2b)  # mutant rotor_speeds_squared 10
    np.testing.assert_array_equal(np.asarray(rotor_speeds_squared(jnp.asarray(Ub), P)), w2b)


# ---- realizability: the metrics at one state ----------------------------------------------------


def _metrics(x, acc, U, params=P):
    return realizability(jnp.asarray(x, float), jnp.asarray(acc, float), jnp.asarray(U, float), params)


def test_realizability_metrics_by_hand():
    """Catches any wrong field of realizability() at one state (paper U1, spread, force, tilts, lateral_delivered, Ω²,
    the flags).

    Every field at a tilted, moving state (mutants realizability: U1_paper, spread, force,
    required_tilt, tilt, lateral_delivered, omega2 from (|f|, U2, U3, U4), the flags)."""
    x = _x(ANG, VEL)
    U = np.array([-3.0, 4.0, 12.0, 0.5, -0.25, 0.125])
    r = _metrics(x, ACC, U)
    f = _f_hand(x, ACC)
    fn = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    b3 = _b3(*ANG)
    assert float(r.U1_paper) == 13.0  # √(9 + 16 + 144)
    assert float(r.spread) == (12.0 - 3.0) / 12.0
    assert float(r.force) == pytest.approx(fn, rel=1e-15)
    assert float(r.required_tilt) == pytest.approx(math.atan2(math.hypot(f[0], f[1]), f[2]), rel=1e-14)
    assert float(r.tilt) == pytest.approx(math.acos(b3[2]), rel=1e-13)
    u1 = min(max(f @ b3, 0.0), TMAX)
    assert 0 < u1 < TMAX
    lat = u1 * (b3[0] * f[0] + b3[1] * f[1]) / (f[0] ** 2 + f[1] ** 2)
    assert float(r.lateral_delivered) == pytest.approx(lat, rel=1e-13)
    s, a, b, c = fn / KF, 0.5 / KF, -0.25 / KF, 0.125 / KM
    w2 = [(s + c) / 4 - a / 2, (s - c) / 4 + b / 2, (s + c) / 4 + a / 2, (s - c) / 4 - b / 2]
    np.testing.assert_allclose(np.asarray(r.omega2), w2, rtol=1e-14)
    assert min(w2) > 0 and not bool(r.negative_omega2)
    # numpy U gives the same (an index past the end raises there, JAX clamps it: mutant realizability 26)
    np.testing.assert_array_equal(np.asarray(realizability(jnp.asarray(x), jnp.asarray(ACC), U, P).omega2), r.omega2)
    assert fn < TMAX and not bool(r.over_thrust)
    # one rotor speed squared negative (a large roll torque): negative_omega2
    assert bool(_metrics(x, ACC, np.array([-3.0, 4.0, 12.0, 40.0, 0.0, 0.0])).negative_omega2)
    # over the thrust limit
    assert bool(_metrics(x, ACC, U, _params(thrust_max=fn / 2)).over_thrust)


def test_realizability_at_the_edges_of_its_flags():
    """Catches the flags wrong at their edges: |f| = thrust_max called over thrust, Ω² = 0 called negative.

    |f| = thrust_max exactly is not over; Ω² = 0 exactly is not negative (mutants realizability
    `>=` in over_thrust, `<=` in negative_omega2). m = 2, g = 8 at rest: f = (0, 0, 16), |f| = 16."""
    p = _params(m=2.0, g=8.0, thrust_max=16.0)
    x = _x()
    # Ω² = ((s + c)/2 − a, (s − c)/2 + b, (s + c)/2 + a, (s − c)/2 − b)/2 with s = 32, c = 0, a = 16, b = 0
    r = _metrics(x, np.zeros(6), np.array([1.0, 1.0, 1.0, 8.0, 0.0, 0.0]), p)
    assert float(r.force) == 16.0
    np.testing.assert_array_equal(np.asarray(r.omega2), [0.0, 8.0, 16.0, 8.0])
    assert not bool(r.negative_omega2) and not bool(r.over_thrust)
    assert float(r.required_tilt) == 0.0 and float(r.tilt) == 0.0
    assert float(r.spread) == 0.0 and float(r.U1_paper) == math.sqrt(3.0)
    assert np.isnan(float(r.lateral_delivered))  # no horizontal force at all


def test_lateral_delivered_needs_a_horizontal_force_over_1_percent_of_the_weight():
    """Catches lateral_delivered defined at a horizontal force of exactly 1 % of m·g, or the threshold moved.

    Exactly 1 % of m·g is not enough (NaN), 2 % is (mutants realizability `big`: `>=`, 0.01 → 1.01,
    the squares, m or g dropped). m = 2, g = 8: the horizontal force m·a_x = 0.01·m·g to the bit."""
    p = _params(m=2.0, g=8.0, thrust_max=100.0)
    x = _x()
    one = 0.01 * 2.0 * 8.0
    edge = np.array([one / 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # m·a_x = one exactly (powers of 2)
    assert 2.0 * edge[0] == one
    assert np.isnan(float(_metrics(x, edge, np.ones(6), p).lateral_delivered))
    # 2 % of the weight along y at zero tilt: b3 = e3, nothing of it is delivered (0, not NaN)
    two = np.array([0.0, 2 * one / 2.0, 0.0, 0.0, 0.0, 0.0])
    assert float(_metrics(x, two, np.ones(6), p).lateral_delivered) == 0.0
    # tilted by θ: b3 = (sin θ, 0, cos θ), force (F_x, 0, 16): delivered = clip(f·b3)·sin θ·F_x/F_x²
    th = 0.1
    for fx in (2 * one, 0.5):
        acc = np.array([fx / 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        u1 = fx * math.sin(th) + 16.0 * math.cos(th)
        got = float(_metrics(_x((0.0, th, 0.0)), acc, np.ones(6), p).lateral_delivered)
        assert got == pytest.approx(u1 * math.sin(th) * fx / fx**2, rel=1e-13)


# ---- realizability: the summary over a trajectory -----------------------------------------------


def test_summarize_realizability_numbers_by_hand():
    """Catches a summary number under another key, reduced by the wrong statistic, or with undefined states counted.

    Four states with known force, tilt, Ω², spread and lateral command; every summary number by
    hand (mutants summarize_realizability: each key, mean/median/max, the NaN filters)."""
    p = _params(m=2.0, g=8.0, thrust_max=20.0)
    th = 0.25
    xs = np.stack([_x(), _x((0.0, th, 0.0)), _x(), _x((0.0, 0.0, 0.0))])
    # forces: (0,0,16); (1.5·2 = 3, 0, 16); (0,0,2·(8 + 4) = 24); (0, 0, 2·(8+2) = 20)
    acc = np.array(
        [
            [0.0, 0.0, 0.0, 0, 0, 0],
            [1.5, 0.0, 0.0, 0, 0, 0],
            [0.0, 0.0, 4.0, 0, 0, 0],
            [0.0, 0.0, 2.0, 0, 0, 0],
        ]
    )
    nan = np.nan
    U = np.array(
        [
            [nan, nan, 16.0, 0.0, 0.0, 0.0],  # U1x, U1y undefined
            [2.0, 4.0, 8.0, 0.0, 0.0, 0.0],  # spread 6/8
            [1.0, 1.0, 4.0, 0.0, 0.0, 0.0],  # spread 3/4 … but U4 makes one Ω² negative:
            [3.0, 3.0, 3.0, 0.0, 0.0, 0.0],  # spread 0
        ]
    )
    U[2, 5] = 24.0 / KF * KM * 2  # c = s·2: (s − c)/2 < 0
    out = summarize_realizability(xs, acc, U, p)
    u1 = 3.0 * math.sin(th) + 16.0 * math.cos(th)
    assert out == {
        "n_states": 4,
        "fraction_over_thrust": 0.25,  # 24 > 20; 20 is not over
        "fraction_negative_omega2": 0.25,
        "max_force_N": 24.0,
        "median_force_N": pytest.approx((math.hypot(3.0, 16.0) + 20.0) / 2, rel=1e-15),
        "thrust_max_N": 20.0,
        "median_required_tilt_rad": 0.0,
        "max_actual_tilt_rad": pytest.approx(th, rel=1e-13),
        "n_states_with_lateral_command": 1,
        "median_lateral_delivered": pytest.approx(u1 * math.sin(th) / 3.0, rel=1e-13),
        "median_spread": 0.75,
        "fraction_U1_undefined": 0.25,
    }


def test_summarize_realizability_without_lateral_command_or_defined_spread():
    """Catches a summary reporting a number (not None) where no state has a lateral command or a defined spread.

    No horizontal command anywhere: median_lateral_delivered is None (0 states); every spread NaN:
    median_spread None; U1 undefined everywhere (mutants summarize_realizability: the `if` branches)."""
    p = _params(m=2.0, g=8.0, thrust_max=20.0)
    xs = np.stack([_x()] * 4)  # 4 states, as above: the same compiled operations
    acc = np.zeros((4, 6))
    U = np.full((4, 6), np.nan)
    U[:, 3:] = 0.0
    out = summarize_realizability(xs, acc, U, p)
    assert out["n_states_with_lateral_command"] == 0 and out["median_lateral_delivered"] is None
    assert out["median_spread"] is None and out["fraction_U1_undefined"] == 1.0
    assert out["fraction_over_thrust"] == 0.0 and out["max_force_N"] == 16.0 and out["n_states"] == 4
