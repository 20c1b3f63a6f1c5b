"""Independent checks of the paper's equations: autodiff vs the hand-written partials,
the identity dL/dt = -Σ δ_i vel_i² (eq. 29), plant∘controls vs closed loop, and the
printed forms of eqs. (1), (8)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_states

import lbcs_jax as lb


@pytest.mark.parametrize("which", [1, 2])
def test_hand_written_partials_equal_autodiff(which):
    p = lb.scenario(which).params
    for x in random_states(p, 50, seed=which):
        ad = np.asarray(lb.paper.lyapunov_grad(x, p))
        pr = lb.paper.lyapunov_partials(x, p)
        hand = np.concatenate([pr.f[:3], pr.g[:3], pr.f[3:] * x[6:9], pr.g[3:] * x[9:12]])
        # Per component, relative to the component (floored at 1e-10 of the gradient's scale).
        scale = np.maximum(np.abs(ad), 1e-10 * np.max(np.abs(ad)))
        assert np.max(np.abs(hand - ad) / scale) <= 1e-10


def test_partials_detect_a_wrong_gain():
    # The comparison above must be able to fail: a perturbed ξ1 in the hand-written g1 is caught.
    p = lb.scenario(1).params
    x = random_states(p, 1, seed=3)[0]
    q = p._replace(gains=p.gains._replace(xi=p.gains.xi.at[0].mul(1.001)))
    ad = np.asarray(lb.paper.lyapunov_grad(x, p))
    g1 = float(lb.paper.lyapunov_partials(x, q).g[0])
    assert abs(g1 - ad[3]) / abs(ad[3]) > 1e-6


@pytest.mark.parametrize("which", [1, 2])
def test_lyapunov_derivative_identity_eq29(which):
    p = lb.scenario(which).params
    for x in random_states(p, 50, seed=10 + which):
        ldot = float(jnp.dot(lb.paper.lyapunov_grad(x, p), lb.paper.closed_loop(x, p)))
        expect = float(lb.paper.lyapunov_rate(x, p))
        assert expect < 0
        assert abs(ldot - expect) <= 1e-9 * abs(expect)


def test_printed_eq31_sign_would_violate_eq29():
    # Eq. (31) as printed (no minus sign) gives dL/dt = 2 Σ f_i vel_i + Σ δ_i vel_i²; at the
    # target with a level attitude the f_i, g_i (i ≤ 3) vanish, so L would grow at +Σ δ vel².
    p = lb.scenario(1).params
    x = np.zeros(12)
    x[:3] = np.asarray(p.target.tau)
    x[6:12] = [0.3, -0.2, 0.4, 0.1, -0.1, 0.2]
    xd = np.asarray(lb.paper.closed_loop(x, p))
    printed = xd.copy()
    printed[6:] = -printed[6:]
    grad = np.asarray(lb.paper.lyapunov_grad(x, p))
    expect = float(np.sum(np.asarray(p.gains.delta) * x[6:] ** 2))
    assert grad @ printed == pytest.approx(expect, rel=1e-9)
    assert grad @ xd == pytest.approx(-expect, rel=1e-9)


@pytest.mark.parametrize("which", [1, 2])
def test_plant_of_controls_equals_closed_loop_at_tilted_states(which):
    p = lb.scenario(which).params
    xs = random_states(p, 40, seed=20 + which, tilt=0.6)
    xs[:, 3:6] = np.sign(xs[:, 3:6]) * np.maximum(np.abs(xs[:, 3:6]), 0.05)  # well away from zero tilt
    for x in xs:
        U = lb.paper.controls(x, p)
        assert bool(jnp.all(lb.paper.controls_defined(x, p)))
        lhs = np.asarray(lb.paper.plant(x, U, p))
        rhs = np.asarray(lb.paper.closed_loop(x, p))
        np.testing.assert_allclose(lhs, rhs, rtol=1e-8, atol=1e-8 * np.max(np.abs(rhs)))


def test_controls_flag_the_zero_tilt_singularity(sc1):
    x0 = sc1.x0  # the paper's own initial state: level attitude
    ok = np.asarray(lb.paper.controls_defined(x0, sc1.params))
    U = np.asarray(lb.paper.controls(x0, sc1.params))
    assert ok.tolist() == [False, False, True, True, True, True]
    assert np.isnan(U[:2]).all() and np.isfinite(U[2:]).all()
    # Composing naively gives NaN/inf while the closed loop is finite there.
    assert np.isfinite(np.asarray(lb.paper.closed_loop(x0, sc1.params))).all()
    num_only = np.asarray(lb.paper.plant(x0, jnp.where(jnp.isnan(U), 0.0, U), sc1.params))
    assert np.isfinite(num_only).all()


def test_rotation_matrix_is_a_rotation_and_thrust_column():
    rng = np.random.default_rng(0)
    for ang in rng.uniform(-1.2, 1.2, (20, 3)):
        R = np.asarray(lb.paper.rotation_matrix(ang))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert abs(np.linalg.det(R) - 1) < 1e-14
        np.testing.assert_allclose(R[:, 2], np.asarray(lb.paper.thrust_directions(ang)), atol=1e-15)
        # eq. (1) is the Z-Y-X (yaw-pitch-roll) product.
        f, t, s = ang
        Rz = np.array([[np.cos(s), -np.sin(s), 0], [np.sin(s), np.cos(s), 0], [0, 0, 1]])
        Ry = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(f), -np.sin(f)], [0, np.sin(f), np.cos(f)]])
        np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-14)


def test_transformation_matrix_as_printed():
    f, t, s = 0.3, -0.2, 0.7
    Rt = np.asarray(lb.paper.transformation_matrix(jnp.array([f, t, s])))
    expect = np.array(
        [[1, 0, -np.sin(t)], [0, np.cos(f), np.cos(t) * np.sin(s)], [0, -np.sin(f), np.cos(f) * np.cos(t)]]
    )
    np.testing.assert_allclose(Rt, expect, atol=1e-15)


def test_posture_arms_equal_printed_eq8(sc2):
    p = sc2.params
    l = float(p.physical.l)
    t1, t2, t3 = np.asarray(p.target.tau)
    for x in random_states(p, 30, seed=7):
        X, Y, Z, f, t, s = x[:6]
        cf, sf, ct, st, cs, ss = np.cos(f), np.sin(f), np.cos(t), np.sin(t), np.cos(s), np.sin(s)
        printed = np.array(
            [
                X + l * ct * cs - (t1 + l),
                Y + l * ct * ss - t2,
                Z - l * st - t3,
                X + l * sf * st * cs - l * cf * ss - t1,
                Y + l * cf * cs + l * sf * st * ss - (t2 + l),
                Z + l * sf * ct - t3,
            ]
        )
        np.testing.assert_allclose(np.asarray(lb.paper.posture_arms(x, p)), printed, rtol=1e-12, atol=1e-13)


def test_potentials_at_the_equilibrium(sc1):
    p = sc1.params
    xe = np.zeros(12)
    xe[:3] = np.asarray(p.target.tau)
    assert float(lb.paper.attractive_potential(xe, p)) == 0.0
    assert float(lb.paper.auxiliary(xe, p)) == pytest.approx(float(p.gains.eps) ** 2)
    np.testing.assert_array_equal(np.asarray(lb.paper.closed_loop(xe, p)), np.zeros(12))
    # L at the equilibrium is G·(barrier sum) = ε²·Σ(...): tiny but positive.
    assert 0 < float(lb.paper.lyapunov(xe, p)) < 1e-20
    assert bool(lb.paper.in_domain(xe, p))
    x_out = xe.copy()
    x_out[8] = float(p.limits.vel_max[2])  # u on its bound: D3 = 0
    assert not bool(lb.paper.in_domain(x_out, p))


def test_plant_matches_eq6_by_hand(sc1):
    p = sc1.params
    ph = p.physical
    x = random_states(p, 1, seed=9)[0]
    U = np.array([3.0, -2.0, 25.0, 0.1, -0.2, 0.05])
    xd = np.asarray(lb.paper.plant(x, U, p))
    f, t, s = x[3:6]
    m, k = float(ph.m), np.asarray(ph.kappa)
    vdot = U[0] / m * (np.cos(f) * np.sin(t) * np.cos(s) + np.sin(f) * np.sin(s)) - k[0] * x[6] / m
    udot = U[2] / m * np.cos(f) * np.cos(t) - float(ph.g) - k[2] * x[8] / m
    rdot = U[5] / float(ph.Iz) - k[5] * x[11] / float(ph.Iz)
    qdot = float(ph.l) / float(ph.Ix) * U[3] - float(ph.l) * k[3] * x[9] / float(ph.Ix)
    np.testing.assert_allclose(xd[[6, 8, 9, 11]], [vdot, udot, qdot, rdot], rtol=1e-13)
    np.testing.assert_array_equal(xd[:6], x[6:12])


def test_jit_eager_vmap_loop_and_per_sample_params_agree(sc1, sc2):
    xs = random_states(sc1.params, 8, seed=11)
    eager = np.stack([np.asarray(lb.paper.closed_loop(x, sc1.params)) for x in xs])
    jitted = np.stack([np.asarray(jax.jit(lb.paper.closed_loop)(x, sc1.params)) for x in xs])
    vm = np.asarray(jax.vmap(lb.paper.closed_loop, (0, None))(xs, sc1.params))
    np.testing.assert_allclose(jitted, eager, rtol=1e-14, atol=0)
    np.testing.assert_allclose(vm, eager, rtol=1e-14, atol=0)
    # A batch carrying per-sample params: alternate Table 1 and Table 2.
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b] * 4), sc1.params, sc2.params)
    lb.params.validate_params(both)
    mixed = np.asarray(jax.vmap(lb.paper.closed_loop)(xs, both))
    sep = np.stack([np.asarray(lb.paper.closed_loop(x, (sc1 if i % 2 == 0 else sc2).params)) for i, x in enumerate(xs)])
    np.testing.assert_allclose(mixed, sep, rtol=1e-14, atol=0)
    Lm = np.asarray(jax.vmap(lb.paper.lyapunov)(xs, both))
    Ls = np.array([float(lb.paper.lyapunov(x, (sc1 if i % 2 == 0 else sc2).params)) for i, x in enumerate(xs)])
    np.testing.assert_allclose(Lm, Ls, rtol=1e-14)
