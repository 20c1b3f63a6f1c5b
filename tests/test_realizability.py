"""The physical single-thrust model against the paper's decoupled one, and eq. (4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_states

import lbcs_jax as lb
from lbcs_jax.formulation import FORMULATIONS, to_barrier
from lbcs_jax.model import inputs_for_accelerations, thrust_directions
from lbcs_jax.realizability import (
    commanded_force,
    inputs_from_rotor_speeds_squared,
    physical_closed_loop,
    physical_plant,
    realizability,
    rotor_speeds_squared,
)


def test_models_agree_where_the_three_thrusts_are_equal_and_differ_by_the_formula(sc1):
    p = sc1.params
    m = float(p.physical.m)
    for x in random_states(p, 10, seed=60, tilt=0.6):
        U1, tq = 23.0, jnp.array([0.1, -0.05, 0.02])
        same = lb.paper.plant(x, jnp.concatenate([jnp.full(3, U1), tq]), p)
        np.testing.assert_allclose(np.asarray(same), np.asarray(physical_plant(x, U1, tq, p)), rtol=1e-14, atol=1e-14)
        U = jnp.array([30.0, 12.0, 25.0])
        diff = np.asarray(lb.paper.plant(x, jnp.concatenate([U, tq]), p) - physical_plant(x, U1, tq, p))
        expect = np.concatenate([np.zeros(6), np.asarray((U - U1) * thrust_directions(x[3:6])) / m, np.zeros(3)])
        np.testing.assert_allclose(diff, expect, rtol=1e-12, atol=1e-13)


def test_rotor_speeds_invert_eq4(sc1):
    p = sc1.params
    rng = np.random.default_rng(0)
    for _ in range(20):
        U = jnp.array([rng.uniform(5, 40), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-0.05, 0.05)])
        w2 = rotor_speeds_squared(U, p)
        back = np.asarray(inputs_from_rotor_speeds_squared(w2, p))
        np.testing.assert_allclose(back, np.asarray(U), rtol=1e-12, atol=1e-13 * float(U[0]))  # Ω² ~ 1e5: cancellation
    hover = rotor_speeds_squared(jnp.array([float(p.physical.m * p.physical.g), 0.0, 0.0, 0.0]), p)
    np.testing.assert_allclose(np.asarray(hover), np.full(4, float(p.physical.m * p.physical.g) / 4 / 1.36e-5))


def test_physical_barrier_field_is_the_chain_rule_of_the_natural_one(sc2):
    p = sc2.params
    vmax = np.asarray(p.limits.vel_max)
    F = FORMULATIONS["physical"]
    for x in random_states(p, 20, seed=61, vel_frac=0.95):
        xd = np.asarray(physical_closed_loop(x, p))
        yd = np.asarray(F.vector_field(to_barrier(x, p), p))
        np.testing.assert_allclose(yd[:6], xd[:6], rtol=1e-13)
        np.testing.assert_allclose(yd[6:], xd[6:] / (vmax * (1 - (x[6:] / vmax) ** 2)), rtol=1e-8, atol=1e-12)


def test_physical_thrust_is_the_clipped_projection(sc1):
    p = sc1.params
    x = random_states(p, 1, seed=62, tilt=0.3)[0]
    acc_cmd = lb.paper.commanded_accelerations(x, p)
    f = np.asarray(commanded_force(x, acc_cmd, p))
    b3 = np.asarray(thrust_directions(x[3:6]))
    u1 = np.clip(f @ b3, 0, float(p.physical.thrust_max))
    acc = np.asarray(FORMULATIONS["physical"].accelerations(to_barrier(x, p), p))
    expect = u1 * b3 / 2.0 - np.asarray(p.physical.kappa[:3]) * x[6:9] / 2.0 - np.array([0, 0, 9.8])
    np.testing.assert_allclose(acc[:3], expect, rtol=1e-9)


def test_realizability_metrics_at_the_level_start(sc1):
    p = sc1.params
    x = np.asarray(sc1.x0)
    acc = lb.paper.commanded_accelerations(x, p)
    U, _ = inputs_for_accelerations(x, acc, p)
    r = realizability(x, acc, U, p)
    assert np.isnan(float(r.U1_paper))  # U1x, U1y undefined at zero tilt
    assert float(r.force) > 1e5 and bool(r.over_thrust)  # u̇ ≈ 5.5e4 m/s² is commanded
    assert float(r.tilt) == 0.0
    assert float(r.required_tilt) == pytest.approx(
        np.arctan2(np.hypot(*np.asarray(commanded_force(x, acc, p))[:2]), float(commanded_force(x, acc, p)[2]))
    )


def test_physical_model_runs_inside_sweep(sc1):
    from lbcs_jax.sweep import place, sweep

    x0s = place(np.zeros(12), ["z"], np.array([[-0.5], [0.5]]), sc1.params)
    s = lb.Settings(formulation="physical", solver="tsit5", n_save=41, max_steps=30_000)
    res = sweep(x0s, sc1.params, 10.0, settings=s, chunk_size=2, progress=False)
    for i in range(2):
        one = lb.simulate(x0s[i], sc1.params, 10.0, settings=s)
        assert res.label[i] == one.label
    jax.jit(jax.vmap(physical_closed_loop, (0, None)))(jnp.asarray(x0s), sc1.params)
