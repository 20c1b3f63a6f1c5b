"""What L proves under disturbances (lbcs_jax.robust_certify): the bounds against autodiff of L along
the perturbed field, the wind certificates against the implemented loop, planted errors caught."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.certify import barrier_floor
from lbcs_jax.controller import closed_loop, commanded_accelerations
from lbcs_jax.lyapunov import in_domain, lyapunov
from lbcs_jax.robust_certify import (
    critical_wind,
    lyapunov_rate_bound,
    max_sampling_period,
    perturbed_lyapunov_rate,
    shifted_growth_bound,
    shifted_lyapunov,
    shifted_lyapunov_rate,
    steady_offset,
    wind_acceleration,
    wind_hold_time,
    worst_disturbance,
    zoh_input_error_bound,
)

TABLE1 = lb.scenario(1).params
SOFT = lb.make_params(eps=1e-2, gamma=(0.5, 1.0, 0.3, 2.0, 2.0, 2.0), delta=(0.5, 1.0, 2.0, 1.0, 1.0, 1.0))
"""A gain set whose barrier terms are not negligible (ε = 1e-2 makes f4..f6 − 1 visible)."""
TILTED = jnp.concatenate([TABLE1.target.tau, jnp.array([0.05, 0.05, 0.0]), jnp.zeros(6)])
"""At rest on the target with a small roll and pitch, so that U1x, U1y of eq. (30) are defined."""


def _states(params, n, rng, frac=0.999):
    """Random states in D(L): positions within 3 m of the target, angles and velocities up to ``frac``
    of their bounds (near the velocity barrier, where ∂L/∂vel is large)."""
    lim = params.limits
    pos = np.asarray(params.target.tau) + rng.uniform(-3, 3, (n, 3))
    ang = rng.uniform(-frac, frac, (n, 3)) * np.asarray(lim.angle_max)
    vel = rng.uniform(-frac, frac, (n, 6)) * np.asarray(lim.vel_max)
    return jnp.asarray(np.concatenate([pos, ang, vel], axis=1))


def _autodiff_rate(x, params, d, fn=lyapunov):
    """d/dt fn along the closed loop (31) with its accelerations perturbed by d, by jax.jvp."""
    field = closed_loop(x, params).at[6:12].add(d)
    return jax.jvp(lambda y: fn(y, params), (x,), (field,))[1]


@pytest.mark.parametrize("params", [TABLE1, SOFT], ids=["table1", "soft"])
def test_rate_bound_dominates_autodiff_and_is_attained(params):
    """L̇ by autodiff along the perturbed field ≤ lyapunov_rate_bound for random |d_i| ≤ D_i, with
    equality for worst_disturbance. Wrong answers caught: the disturbance work with its sign flipped,
    or without the barrier factor f_{i+3} (∂L/∂vel_i taken as vel_i), which falls below the autodiff
    L̇ at the worst-case disturbance."""
    rng = np.random.default_rng(0)
    xs = _states(params, 64, rng)
    D = jnp.asarray(rng.uniform(0.0, 2.0, (64, 6)))
    d = D * jnp.asarray(rng.uniform(-1, 1, (64, 6)))
    auto = jax.vmap(lambda x, dd: _autodiff_rate(x, params, dd))(xs, d)
    ident = jax.vmap(lambda x, dd: perturbed_lyapunov_rate(x, params, dd))(xs, d)
    bound = jax.vmap(lambda x, DD: lyapunov_rate_bound(x, params, DD))(xs, D)
    scale = jnp.abs(auto) + jax.vmap(lambda x, DD: jnp.sum(jnp.abs(_grad_vel(x, params)) * DD))(xs, D) + 1.0
    np.testing.assert_allclose(ident, auto, rtol=0, atol=1e-9 * float(jnp.max(scale)))
    assert bool(jnp.all(bound >= auto - 1e-10 * scale))
    worst = jax.vmap(lambda x, DD: worst_disturbance(x, params, DD))(xs, D)
    auto_w = jax.vmap(lambda x, dd: _autodiff_rate(x, params, dd))(xs, worst)
    np.testing.assert_allclose(bound, auto_w, rtol=1e-9, atol=1e-9)
    # planted: the sign of the work flipped, and the barrier factor f_{i+3} dropped
    vel = xs[:, 6:12]
    diss = jnp.sum(params.gains.delta * vel * vel, axis=1)
    flipped = -diss - jnp.sum(_grad_vel_b(xs, params) * worst, axis=1)
    no_factor = -diss + jnp.sum(jnp.abs(vel) * D, axis=1)
    assert bool(jnp.any(flipped < auto_w - 1e-6 * scale))
    assert bool(jnp.any(no_factor < auto_w - 1e-6 * scale))


def _grad_vel(x, params):
    return jax.grad(lyapunov)(x, params)[6:12]


def _grad_vel_b(xs, params):
    return jax.vmap(lambda x: _grad_vel(x, params))(xs)


def test_shifted_function_rate_and_growth_bound():
    """Ẇ of W = L − d·e by autodiff equals shifted_lyapunov_rate, and is ≤ Q(w) at random states of
    R(w) = {W ≤ ε²B_min + w}. Wrong answers caught: W's rate taken as L's (the work f_{i+3}·vel·d
    instead of (f_{i+3} − 1)·vel·d), and a wind force not divided by m (wind_acceleration)."""
    params = SOFT
    rng = np.random.default_rng(1)
    wind = jnp.array([1.2, -0.8, 0.5])
    d = wind_acceleration(wind, params)
    assert float(d[0]) == pytest.approx(1.2 / float(params.physical.m))  # planted: wind, not wind/m
    xs = (
        _states(params, 256, rng, frac=0.3)
        .at[:, 0:3]
        .set(jnp.asarray(np.asarray(params.target.tau) + rng.uniform(-0.05, 0.05, (256, 3))))
    )
    auto = jax.vmap(lambda x: _autodiff_rate(x, params, d, shifted_lyapunov_fn(d)))(xs)
    ident = jax.vmap(lambda x: shifted_lyapunov_rate(x, params, d))(xs)
    np.testing.assert_allclose(ident, auto, rtol=1e-9, atol=1e-9)
    as_L = jax.vmap(lambda x: perturbed_lyapunov_rate(x, params, d))(xs)  # planted: L's rate for W's
    assert float(jnp.max(jnp.abs(as_L - auto))) > 1e-3
    floor = params.gains.eps**2 * barrier_floor(params)
    w = jax.vmap(lambda x: shifted_lyapunov(x, params, d))(xs) - floor
    q = jax.vmap(lambda ww: shifted_growth_bound(ww, params, d))(w)
    finite = jnp.isfinite(q)
    assert int(jnp.sum(finite)) > 20
    assert bool(jnp.all(jnp.where(finite, auto <= q, True)))


def shifted_lyapunov_fn(d):
    return lambda y, p: shifted_lyapunov(y, p, d)


def test_barrier_removes_authority_at_the_velocity_bound():
    """D(L) is not invariant under any constant force: near |v| = vmax the commanded acceleration
    −(f1 + δ1 v)/f4 vanishes (f4 ~ 1/D1²), so an outward d = 0.01 m/s² wins. Wrong answer caught: the
    claim that the velocity barrier pushes back harder near the bound (|v̇| growing as D1 → 0)."""
    params = SOFT
    for gap in (1e-3, 1e-5, 1e-7):
        x = jnp.concatenate([params.target.tau + 0.5, jnp.array([0.1, 0.1, 0.0]), jnp.zeros(6)])
        x = x.at[6].set(float(params.limits.vel_max[0]) * (1 - gap))
        acc = commanded_accelerations(x, params)[0]
        if gap <= 1e-5:
            assert abs(float(acc)) < 0.01
    assert abs(float(acc)) < 1e-4


def test_steady_offset_is_the_implemented_loops_equilibrium():
    """The implemented loop (2 kHz, wind = 60 N up) started at steady_offset stays there. Wrong answers
    caught: an offset computed without the factor f6 (f3 = d3, i.e. d3 not multiplied by f_{k+3}) or
    with wind instead of wind/m, both of which drift away."""
    params = TABLE1
    wind = jnp.array([0.0, 0.0, 60.0])
    xw = steady_offset(params, wind)
    res = closed_loop(xw, params)[6:12] + wind_acceleration(wind, params)
    assert float(jnp.max(jnp.abs(res))) < 1e-9
    assert float(xw[2] - params.target.tau[2]) > 0  # pushed up by an upward wind
    imp = lb.Implementation(control_rate_hz=2000.0, wind=np.asarray(wind))
    drift = {}
    for name, start in {"right": xw, "no_m": steady_offset(params, wind * float(params.physical.m))}.items():
        run = lb.simulate_implemented(start, params, 1.0, implementation=imp)
        assert run.label != "violated"
        drift[name] = float(jnp.max(jnp.abs(run.x_end[0:6] - xw[0:6])))
    offset = float(jnp.max(jnp.abs(xw[0:6] - jnp.concatenate([params.target.tau, jnp.zeros(3)]))))
    assert drift["right"] < 1e-3 * offset
    assert drift["no_m"] > 0.1 * offset


def test_wind_certificate_against_the_implemented_loop():
    """Lateral wind on Table 1, 2 kHz, no rotor limits, from TILTED: below critical_wind the run stays in
    D(L) over the certified wind_hold_time; 1.1× critical is violated; and every certified time is below
    the simulated violation time. Wrong answer caught: a certificate that ignores the barrier's work
    (Q = 0, i.e. W non-increasing), which would hold 30 N and 40 N forever — the loop violates them."""
    params = TABLE1
    crit = float(critical_wind(TILTED, params, jnp.array([1.0, 0.0, 0.0])))
    k = 1.0 + float(barrier_floor(params))
    assert crit == pytest.approx(float(params.physical.m) * np.sqrt(k), rel=1e-3)
    assert float(wind_hold_time(TILTED, params, jnp.array([1.1 * crit, 0, 0]))) == 0.0
    assert float(wind_hold_time(TILTED, params, jnp.array([0.0, 0, 0]))) == np.inf
    t_held = float(wind_hold_time(TILTED, params, jnp.array([20.0, 0, 0])))
    assert t_held > 1.0
    run = lb.simulate_implemented(
        TILTED, params, min(t_held, 4.0), implementation=lb.Implementation(control_rate_hz=2000.0, wind=(20.0, 0, 0))
    )
    assert run.label != "violated"
    above = lb.simulate_implemented(
        TILTED, params, 1.0, implementation=lb.Implementation(control_rate_hz=2000.0, wind=(1.1 * crit, 0, 0))
    )
    assert above.label == "violated"
    for W in (30.0, 40.0):
        r = lb.simulate_implemented(
            TILTED, params, 10.0, implementation=lb.Implementation(control_rate_hz=2000.0, wind=(W, 0, 0))
        )
        assert r.label == "violated"
        assert 0 < float(wind_hold_time(TILTED, params, jnp.array([W, 0, 0]))) < float(r.violation_time)
    assert bool(in_domain(TILTED, params))


def test_sampling_period_condition():
    """lyapunov_rate_bound with the hold error of zoh_input_error_bound changes sign at
    max_sampling_period, which is 0 at rest, ∝ |vel| near it, and halves with one period of delay. Wrong answer caught:
    a period condition without the speed S (bound negative above h*)."""
    params = SOFT
    x = jnp.concatenate([params.target.tau + 0.3, jnp.array([0.1, -0.1, 0.2]), jnp.full(6, 0.3)])
    lip, S = 50.0, 2.0
    h = float(max_sampling_period(x, params, lipschitz=lip, speed=S))
    assert 0 < h < np.inf
    for f, sign in ((0.99, -1), (1.01, 1)):
        D = zoh_input_error_bound(period=f * h, lipschitz=lip, speed=S)
        assert np.sign(float(lyapunov_rate_bound(x, params, jnp.full(6, D)))) == sign
    h_delay = float(max_sampling_period(x, params, lipschitz=lip, speed=S, delay_periods=1))
    assert h_delay == pytest.approx(h / 2, rel=1e-9)
    rest = x.at[6:12].set(0.0)
    assert float(max_sampling_period(rest, params, lipschitz=lip, speed=S)) == 0.0
    slow = x.at[6:12].set(0.3e-3)  # h* ∝ |vel| near rest
    assert 0 < float(max_sampling_period(slow, params, lipschitz=lip, speed=S)) < 2e-3 * h
    D_noS = zoh_input_error_bound(period=1.01 * h, lipschitz=lip, speed=1.0)  # planted: S dropped
    assert float(lyapunov_rate_bound(x, params, jnp.full(6, D_noS))) < 0
