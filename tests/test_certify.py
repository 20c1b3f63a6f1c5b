"""Certificates (lbcs_jax.certify): the bounds hold on trajectories and adversarial states,
wrong bounds are caught by the same checks, the linearization matches hand-derived formulas."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import lbcs_jax as lb
from lbcs_jax.certify import (
    barrier_floor,
    dissipation_rate_bound,
    equilibrium,
    linearize,
    lyapunov_floor,
    margin_floors,
    modes,
    rest_level,
    rest_pieces,
    settle_time_bound,
    settled_level,
    trap_radius,
)
from lbcs_jax.cli import main
from lbcs_jax.simulate import STIFF_STEP_CONTROL
from lbcs_jax.sweep import SweepResult, question_answers, question_summary, roa_summary, wilson_interval

STIFF = lb.Settings(rtol=1e-8, atol=1e-8, n_save=41, max_steps=20_000, **STIFF_STEP_CONTROL)


def _soft_params(rng):
    """Random gains, log-uniform over several decades (soft and stiff)."""
    lu = lambda lo, hi, k: tuple(np.exp(rng.uniform(np.log(lo), np.log(hi), k)))
    return lb.make_params(xi=lu(1, 100, 3), gamma=lu(1e-3, 10, 6), delta=lu(0.5, 1000, 6), eps=1e-3)


def _starts(params, n, rng, z_lo=-6.0, z_hi=-2.0):
    tau = np.asarray(params.target.tau)
    amax, vmax = np.asarray(params.limits.angle_max), np.asarray(params.limits.vel_max)
    pos = tau + np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(z_lo, z_hi, n)]
    return np.c_[pos, rng.uniform(-0.1, 0.1, (n, 3)) * amax, rng.uniform(-0.5, 0.5, (n, 6)) * vmax]


_run = jax.jit(jax.vmap(lambda x0, p: lb.simulate_batchable(x0, p, 0.0, 2.0, STIFF), (0, None)))


def _band_violation(traj, params, rate_scale=1.0):
    """Largest relative excess of L(t) below L0 − rate_scale·R·t over the trusted saved points."""
    R = float(dissipation_rate_bound(params)) * rate_scale
    worst = -np.inf
    for i, label in enumerate(traj.label):
        assert label in ("converged", "not_converged", "max_steps"), label
        v = np.asarray(traj.valid[i])
        L, t = np.asarray(traj.L[i])[v], np.asarray(traj.ts[i])[v]
        low = np.maximum(L[0] - R * t, float(lyapunov_floor(params)))
        worst = max(worst, np.max((low - L) / L[0]))
    return worst


@pytest.fixture(scope="module")
def band_runs(sc1):
    rng = np.random.default_rng(0)
    out = [(sc1.params, _starts(sc1.params, 6, rng))]
    out += [(p, _starts(p, 2, rng)) for p in (_soft_params(rng), _soft_params(rng))]
    return [(p, x0s, _run(jnp.asarray(x0s), p)) for p, x0s in out]


def test_L_stays_inside_the_band_and_a_too_small_rate_is_caught(band_runs):
    for p, _, tr in band_runs:
        assert _band_violation(tr, p) <= 1e-7  # the integration's tolerance, not the bound's
    # Table 1 (δ3 = 1000): u rides its bound, so L falls at almost the largest rate R; a band with
    # half the rate is violated by the same check on the same trajectories.
    p, _, tr = band_runs[0]
    assert _band_violation(tr, p, rate_scale=0.5) > 1e-3


def test_the_trap_holds_along_trajectories(band_runs):
    for p, _, tr in band_runs:
        v = np.asarray(tr.valid)
        L = np.where(v, np.asarray(tr.L), np.inf)
        running = np.minimum.accumulate(L, axis=1)
        dist = np.linalg.norm(np.asarray(tr.xs)[..., :3] - np.asarray(p.target.tau), axis=-1)
        radius = np.asarray(jax.vmap(trap_radius, (0, None))(jnp.asarray(running.ravel()), p)).reshape(L.shape)
        assert np.all((dist <= radius * (1 + 1e-9)) | ~v)


def _random_domain_states(params, n, rng, spread=3.0):
    amax, vmax = np.asarray(params.limits.angle_max), np.asarray(params.limits.vel_max)
    frac = lambda k: np.sign(rng.uniform(-1, 1, (n, k))) * (1 - rng.uniform(0, 1, (n, k)) ** 3)  # near the bounds
    pos = np.asarray(params.target.tau) + rng.normal(0, spread, (n, 3)) * rng.uniform(0, 1, (n, 1)) ** 4
    return np.c_[pos, frac(3) * amax * 0.999, frac(6) * vmax * 0.999]


def _worst(fn, params, x_init, steps=300, lr=0.05):
    """Adversarial search: maximise fn over D(L) from x_init, with angles = amax·tanh(a), vel = vmax·tanh(b)."""
    amax, vmax = params.limits.angle_max, params.limits.vel_max
    tau = params.target.tau

    def state(z):
        return jnp.concatenate([tau + z[:3], amax * jnp.tanh(z[3:6]), vmax * jnp.tanh(z[6:12])])

    def unstate(x):
        return jnp.concatenate([x[:3] - tau, jnp.arctanh(x[3:6] / amax), jnp.arctanh(x[6:12] / vmax)])

    opt = optax.adam(lr)
    loss = jax.jit(jax.value_and_grad(lambda z: -fn(state(z))))

    def run(z):
        s = opt.init(z)
        best = -np.inf
        for _ in range(steps):
            val, g = loss(z)
            best = max(best, -float(val))
            u, s = opt.update(g, s)
            z = optax.apply_updates(z, u)
        return best

    return max(run(unstate(jnp.asarray(x))) for x in x_init)


def test_trap_radius_bounds_the_distance_at_random_and_adversarial_states(sc1, sc2):
    rng = np.random.default_rng(1)
    for p in (sc1.params, sc2.params, _soft_params(rng)):
        xs = _random_domain_states(p, 2000, rng)
        L = np.asarray(jax.vmap(lb.paper.lyapunov, (0, None))(jnp.asarray(xs), p))
        dist = np.linalg.norm(xs[:, :3] - np.asarray(p.target.tau), axis=1)
        ratio = dist / np.asarray(jax.vmap(trap_radius, (0, None))(jnp.asarray(L), p))
        assert np.max(ratio) <= 1.0
        # adversarial: the largest distance per trap radius over D(L)
        score = lambda x, p=p: jnp.linalg.norm(x[:3] - p.target.tau) / trap_radius(lb.paper.lyapunov(x, p), p)
        worst = _worst(score, p, xs[np.argsort(ratio)[-3:]])
        assert worst <= 1.0
        # Tight: at rest and level, V2 = 2 V1, so the ratio reaches sqrt((1 + B)/(3 + B)).
        b = float(barrier_floor(p))
        assert worst >= np.sqrt((1 + b) / (3 + b)) * (1 - 1e-6)


def _settled_states(p, n, rng, tol):
    r, s, w, a = float(p.target.radius), tol["speed_tol"], tol["rate_tol"], tol["angle_tol_frac"]
    d = rng.normal(size=(n, 3))
    e = d / np.linalg.norm(d, axis=1, keepdims=True) * r * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
    corner = lambda k, m: (
        rng.choice([-1.0, 1.0], (n, k)) * np.where(rng.uniform(size=(n, k)) < 0.5, 1.0, rng.uniform(size=(n, k))) * m
    )
    amax = np.asarray(p.limits.angle_max)
    return np.c_[np.asarray(p.target.tau) + e, corner(3, a * amax), corner(3, s), corner(3, w)]


def test_settled_level_bounds_L_on_the_settled_set_and_is_tight(sc1, sc2):
    rng = np.random.default_rng(2)
    tol = dict(speed_tol=0.05, rate_tol=0.05, angle_tol_frac=0.5)
    for p in (sc1.params, sc2.params, _soft_params(rng)):
        level = float(settled_level(p, **tol))
        xs = _settled_states(p, 4000, rng, tol)
        L = np.asarray(jax.vmap(lb.paper.lyapunov, (0, None))(jnp.asarray(xs), p))
        assert np.max(L) <= level
        # adversarial ascent inside the settled set (coordinates clipped to its box and ball)
        amax, r = p.limits.angle_max, p.target.radius

        def inside(z, p=p, amax=amax, r=r):
            e = z[:3] * r / jnp.maximum(1.0, jnp.linalg.norm(z[:3]) / r) / r
            ang = 0.5 * amax * jnp.tanh(z[3:6])
            vel = 0.05 * jnp.tanh(z[6:12])
            return lb.paper.lyapunov(jnp.concatenate([p.target.tau + e, ang, vel]), p)

        best = max(float(inside(jnp.asarray(z))) for z in rng.normal(0, 3, (20, 12)))
        z = jnp.asarray(rng.normal(0, 3, 12))
        g = jax.jit(jax.grad(inside))
        for _ in range(300):
            z = z + 0.05 * jnp.sign(g(z))
            best = max(best, float(inside(z)))
        assert best <= level
        assert best >= 0.95 * level, (best, level)  # not absurdly loose
        # A bound that forgot V2 (the arms) is below what the search finds: the check has teeth.
        l = float(p.physical.l)
        v2 = 0.5 * ((1 + l * 0.5 * float(amax[1] + amax[2])) ** 2 + (1 + l * 0.5 * float(amax[0] + amax[2])) ** 2)
        assert best > level - v2


def _lowest_L_outside_the_settled_set(p, tol, rng, steps=5000, starts=3):
    """Adam descent of L over each piece of the complement of the settled set, in the order of
    :func:`rest_pieces` (|e| > r; one speed, one rate, one angle past its tolerance; either sign),
    everything else free inside D(L): the lowest L found per piece (10,), an upper estimate of the
    infimum there. The position error is scaled by 1/sqrt(1 + B_min) (its weight in L), so that the
    descent is not stiff."""
    amax, vmax, r = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max), float(p.target.radius)
    hi = np.concatenate([vmax, amax]) * (1 - 1e-6)  # speeds, rates, angles (9,), rest_pieces' order
    lo = np.concatenate([[tol["speed_tol"]] * 3, [tol["rate_tol"]] * 3, tol["angle_tol_frac"] * amax]) * (1 + 1e-9)
    tau = jnp.asarray(p.target.tau)
    scale = 1.0 / np.sqrt(1.0 + float(barrier_floor(p)))

    def L_of(z, piece, sign):
        pinned = jnp.arange(9) == piece - 1  # piece 0: the position, 1..9: the coordinate piece-1 above
        q = jnp.where(pinned, sign * (lo + (hi - lo) * jax.nn.sigmoid(z[3:12])), hi * jnp.tanh(z[3:12]))
        n = jnp.linalg.norm(z[0:3])
        e = jnp.where(piece == 0, z[0:3] / n * (r * (1 + 1e-9) + jax.nn.softplus(z[12])), scale * z[0:3])
        return lb.paper.lyapunov(jnp.concatenate([tau + e, q[6:9], q[0:6]]), p)

    opt = optax.adam(optax.exponential_decay(0.1, steps, 0.1))

    def descend(z, piece, sign):
        def body(_, c):
            z, st = c
            up, st = opt.update(jax.grad(L_of)(z, piece, sign), st)
            return optax.apply_updates(z, up), st

        z, _ = jax.lax.fori_loop(0, steps, body, (z, opt.init(z)))
        return L_of(z, piece, sign)

    pieces = np.repeat(np.arange(10), 2 * starts)
    signs = np.tile(np.repeat([1.0, -1.0], starts), 10)
    z0 = rng.normal(0, 0.5, (pieces.size, 13))
    found = np.asarray(jax.jit(jax.vmap(descend))(jnp.asarray(z0), jnp.asarray(pieces), jnp.asarray(signs)))
    return np.array([np.nanmin(found[pieces == k]) for k in range(10)])


def test_rest_level_is_below_L_outside_the_settled_set(sc1):
    """{L ≤ rest_level} ⊂ settled set, piece by piece: the lowest L a descent finds on each piece of the
    complement is above that piece's bound (rest_pieces) and close to it — the position, speed and rate
    pieces to 2 %, the φ and θ pieces to 8 % (the bound's κ(a² + b²) against the true minimum, ≈ 4 %
    above it). Unequal speed and rate tolerances and a large ε, so that no term hides another and the
    floor ε²B_min counts; rest_level is the smallest piece, rounded down."""
    rng = np.random.default_rng(7)
    big_eps = lb.scenario(1, eps=0.05).params  # floor ε²B_min ≈ 2
    cases = [
        (sc1.params, {"speed_tol": 0.05, "rate_tol": 0.5, "angle_tol_frac": 0.5}),
        (sc1.params, {"speed_tol": 0.5, "rate_tol": 0.05, "angle_tol_frac": 0.5}),
        (big_eps, {"speed_tol": 0.1, "rate_tol": 0.2, "angle_tol_frac": 0.4}),
    ]
    for p, tol in cases:
        bound = np.asarray(rest_pieces(p, **tol))
        low = _lowest_L_outside_the_settled_set(p, tol, rng)
        assert np.all(low > bound), (low, bound)
        ratio = low / bound
        assert np.all(ratio[:7] < 1.02) and np.all(ratio[7:9] < 1.08), ratio
        assert float(rest_level(p, **tol)) == pytest.approx(np.min(bound), rel=1e-11)
        assert float(rest_level(p, **tol)) < np.min(bound)
        assert float(rest_level(p, **tol)) < float(settled_level(p, **tol))
    # a state inside every tolerance can have L above the level (it is a sufficient condition)
    p = sc1.params
    x = np.concatenate([np.asarray(p.target.tau) + [0.9, 0.0, 0.0], [0.0, 0.0, 0.0], [0.04, 0.0, 0.0, 0.0, 0.0, 0.0]])
    assert float(lb.paper.lyapunov(jnp.asarray(x), p)) > float(rest_level(p))


def test_rest_level_counts_a_negative_or_nan_tolerance_as_zero(sc1):
    """A piece {|v| > s} with s < 0 is all of D(L): its bound must fall to the floor ε²B_min (L ≥ it
    everywhere), not rise with s² (a planted ½s² would claim L > ½s² + floor for every state)."""
    p = sc1.params
    zero = np.asarray(rest_pieces(p, speed_tol=0.0, rate_tol=0.0, angle_tol_frac=0.0, radius=0.0))
    assert np.allclose(zero, zero[0], rtol=1e-15) and zero[0] > 0  # every piece: the floor alone
    for bad in (-0.3, np.nan):
        got = np.asarray(rest_pieces(p, speed_tol=bad, rate_tol=bad, angle_tol_frac=bad, radius=bad))
        assert np.array_equal(got, zero), bad
        assert float(rest_level(p, speed_tol=bad)) == float(rest_level(p, speed_tol=0.0))


def test_settle_time_bound_is_below_the_observed_settle_time(sc1):
    rng = np.random.default_rng(3)
    p = sc1.params
    tau = np.asarray(p.target.tau)
    x0s = np.zeros((4, 12))
    x0s[:, :3] = tau + np.c_[np.zeros((4, 2)), rng.uniform(-4.0, -2.0, 4)]
    x0s[:, 8] = rng.uniform(-0.9, 0.9, 4)
    s = lb.Settings(rtol=1e-9, atol=1e-9, n_save=301, max_steps=50_000, **STIFF_STEP_CONTROL)
    run = jax.jit(jax.vmap(lambda x0: lb.simulate_batchable(x0, p, 0.0, 30.0, s)))
    tr = run(jnp.asarray(x0s))
    tol = dict(speed_tol=0.05, rate_tol=0.05, angle_tol_frac=0.5)
    amax = np.asarray(p.limits.angle_max)
    settled_any = 0
    for i in range(4):
        v = np.asarray(tr.valid[i])
        xs, ts, L = np.asarray(tr.xs[i])[v], np.asarray(tr.ts[i])[v], np.asarray(tr.L[i])[v]
        inside = (
            (np.linalg.norm(xs[:, :3] - tau, axis=1) <= 1.0)
            & (np.max(np.abs(xs[:, 6:9]), axis=1) <= 0.05)
            & (np.max(np.abs(xs[:, 9:12]), axis=1) <= 0.05)
            & np.all(np.abs(xs[:, 3:6]) <= 0.5 * amax, axis=1)
        )
        if not inside.any():
            continue
        settled_any += 1
        t_settle = ts[np.argmax(inside)]
        bound = float(settle_time_bound(L[0], p, **tol))
        assert 0 < bound <= t_settle
        # restarted at every saved time before settling, the band still does not pass it
        k = ts < t_settle
        restart = ts[k] + np.asarray(jax.vmap(lambda c: settle_time_bound(c, p, **tol))(jnp.asarray(L[k])))
        assert np.max(restart) <= t_settle * (1 + 1e-9)
    assert settled_any >= 3


def test_reach_time_bound_against_the_kinematics(sc2):
    p = sc2.params
    c = lb.certify(sc2.x0, p)
    assert float(c.reach_time_bound) == pytest.approx(89.0, rel=1e-9)  # |Δy| = 90 m at |w| < 1 m/s


def test_certificate_of_scenario_1_settles_the_rest_claim(sc1):
    c = lb.certify(sc1.x0, sc1.params, t1=300.0)
    # independent arithmetic: L0 from lyapunov(), R from Table 1 (δ·vmax², vmax = 1)
    L0 = float(lb.paper.lyapunov(sc1.x0, sc1.params))
    R = 0.01 + 0.05 + 1000 + 2 + 1 + 5
    assert float(c.L0) == L0 and float(c.rate_bound) == pytest.approx(R, rel=1e-11)
    assert float(c.L_lower_t1) == pytest.approx(L0 - 300 * R, rel=1e-10)
    assert float(c.settle_time_bound) == pytest.approx((L0 - float(c.settled_level)) / R, rel=1e-10)
    assert bool(c.cannot_settle_by_t1) and float(c.settle_time_bound) > 2000
    assert len(repr(c)) < 400
    batch = lb.certify(np.stack([sc1.x0, sc1.x0]), sc1.params)
    assert np.shape(batch.L0) == (2,) and "batch of 2" in repr(batch)


def test_certify_refuses_bad_input(sc1):
    with pytest.raises(ValueError, match="unknown tolerance"):
        lb.certify(sc1.x0, sc1.params, speed=0.1)
    with pytest.raises(ValueError, match="angle_tol_frac"):
        lb.certify(sc1.x0, sc1.params, angle_tol_frac=1.0)
    with pytest.raises(ValueError, match="t1"):
        lb.certify(sc1.x0, sc1.params, t1=float("nan"))
    with pytest.raises(ValueError, match="outside D"):
        lb.certify(np.r_[np.zeros(6), 1.0, np.zeros(5)], sc1.params)


def test_margin_floors_hold_on_random_states(sc1):
    rng = np.random.default_rng(4)
    p = sc1.params
    xs = _random_domain_states(p, 3000, rng)
    L = jax.vmap(lb.paper.lyapunov, (0, None))(jnp.asarray(xs), p)
    S = np.asarray(jax.vmap(lb.paper.angle_barriers, (0, None))(jnp.asarray(xs), p))
    D = np.asarray(jax.vmap(lb.paper.velocity_barriers, (0, None))(jnp.asarray(xs), p))
    Sf, Df = jax.vmap(lambda c: margin_floors(c, p))(L)
    assert np.all(S >= np.asarray(Sf)) and np.all(D >= np.asarray(Df))


def _hand_jacobian(p):
    """∂ẋ/∂x at the equilibrium, derived by hand from the printed f1..f6, g1..g6 (docs/certificates.md)."""
    gn, lim, l = p.gains, p.limits, float(p.physical.l)
    eps2 = float(gn.eps) ** 2
    S0, D0 = 0.5 * np.asarray(lim.angle_max) ** 2, 0.5 * np.asarray(lim.vel_max) ** 2
    b = float(np.sum(np.asarray(gn.xi) / S0) + np.sum(np.asarray(gn.gamma) / D0))
    fg = 1 + np.asarray(gn.gamma) * eps2 / D0**2  # f4, f5, f6, g4, g5, g6
    k = np.asarray(gn.xi) * eps2 / S0**2
    d = np.asarray(gn.delta)
    J = np.zeros((12, 12))
    J[0:6, 6:12] = np.eye(6)
    x, y, z, ph, th, ps = range(6)
    rows = {
        6: {x: 3 + b, ps: -l},
        7: {y: 3 + b, ps: l},
        8: {z: 3 + b, th: -l, ph: l},
        9: {z: l, ph: l * l + k[0]},
        10: {z: -l, th: l * l + k[1]},
        11: {y: l, x: -l, ps: 2 * l * l + k[2]},
    }
    for r, entries in rows.items():
        for c, val in entries.items():
            J[r, c] = -val / fg[r - 6]
        J[r, r] = -d[r - 6] / fg[r - 6]
    return J


def test_linearize_matches_the_hand_derived_jacobian_and_finite_differences(sc1, sc2):
    for p in (sc1.params, sc2.params):
        xe = equilibrium(p)
        J = np.asarray(linearize(xe, p))
        np.testing.assert_allclose(J, _hand_jacobian(p), rtol=1e-12, atol=1e-12)
    # away from the equilibrium: central differences of closed_loop
    x = np.asarray(sc1.x0) + np.r_[0.3, -0.2, 84.0, 0.05, -0.04, 0.1, 0.1, -0.2, 0.3, 0.1, 0.05, -0.1]
    J = np.asarray(linearize(x, sc1.params))
    h = 1e-6
    fd = np.stack(
        [
            (
                np.asarray(lb.paper.closed_loop(x + h * e, sc1.params))
                - np.asarray(lb.paper.closed_loop(x - h * e, sc1.params))
            )
            / (2 * h)
            for e in np.eye(12)
        ],
        axis=1,
    )
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(J)))


def test_modes_of_the_lateral_channel_match_its_characteristic_polynomial():
    # With a tiny arm length the x channel decouples: λ² + (δ1/f4) λ + (3 + B_min)/f4 = 0.
    p = lb.make_params(l=1e-9, eps=1e-3)
    md = modes(p)
    b = float(barrier_floor(p)) / (1 - 1e-12)
    f4 = 1 + 0.5 * 1e-6 / 0.5**2
    lam = np.roots([1, 0.01 / f4, (3 + b) / f4])
    got = np.asarray(md.eigenvalues)[np.asarray(md.channel) == "x"]
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(lam), rtol=1e-7)
    i = list(md.channel).index("x")
    assert md.damping_ratio[i] == pytest.approx(0.01 / f4 / (2 * np.sqrt((3 + b) / f4)), rel=1e-6)
    assert md.time_constant[i] == pytest.approx(2 * f4 / 0.01, rel=1e-6)
    assert list(md.time_constant) == sorted(md.time_constant, reverse=True)


def test_every_channel_gets_its_two_modes_even_when_channels_share_eigenvalues(sc1):
    equal = lb.scenario(1, delta=(1000.0, 1000.0, 1000.0, 2.0, 1.0, 5.0)).params  # x, y, z identical blocks
    for p in (sc1.params, equal):
        md = modes(p)
        assert sorted(md.channel) == sorted(("x", "y", "z", "roll", "pitch", "yaw") * 2)
    md = modes(sc1.params)
    z = np.asarray(md.eigenvalues)[np.asarray(md.channel) == "z"]
    decoupled = np.roots([1, 1000.0, 3 + float(barrier_floor(sc1.params))])  # λ² + δ3 λ + (3 + B_min)
    np.testing.assert_allclose(np.sort(z.real), np.sort(decoupled), rtol=1e-3)


def _rows(**cols):
    n = len(cols["outcome"])
    base = {f: np.full(n, np.nan) for f in SweepResult._fields}
    base.update({k: np.asarray(v) for k, v in cols.items()})
    if "L_trusted_until" not in cols:  # L confirmed as long as the positions
        base["L_trusted_until"] = base["trusted_until"]
    return SweepResult(**base)


def test_questions_on_a_hand_labelled_batch():
    C, N, M, LI = (lb.OUTCOMES.index(k) for k in ("converged", "not_converged", "max_steps", "lyapunov_increase"))
    t1 = 10.0
    res = _rows(
        outcome=[C, N, N, M, M, M, LI, N],
        trusted_until=[10, 10, 10, 2.0, 2.0, 2.0, 0.0, 10],
        reach_time=[3.0, np.nan, 4.0, 1.5, np.nan, np.nan, 1.0, np.nan],
        reach_bound=[1.0, 1.0, 1.0, 1.0, 1.0, 12.0, 0.5, 1.0],
        trapped_time=[5.0, np.nan, np.nan, 1.0, np.nan, 0.0, np.nan, np.nan],
        settle_bound=[2.0, 3.0, 1.0, 4.0, 11.0, 30.0, 20.0, 0.0],
        settle_bound_x0=[0.0, 0.0, 0.0, 0.0, 0.0, 30.0, 20.0, 0.0],
        t_end=[10.0, 10.0, 10.0, 2.0, 2.0, 2.0, 1.5, 10.0],
        # sample 7 was never within r_τ at a saved time, but could have been between two of them
        misses_target=[False, True, False, False, False, False, False, False],
    )
    a = question_answers(res, t1)
    #                                 C      N      N      M      M      M      LI     N
    np.testing.assert_array_equal(a["reaches"][0], [1, 0, 1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(a["reaches"][1], [0, 1, 0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(a["certified_trapped"][0], [1, 0, 0, 1, 0, 1, 0, 0])
    np.testing.assert_array_equal(a["certified_trapped"][1], [0, 1, 1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(a["settled"][0], [1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(a["settled"][1], [0, 1, 1, 0, 1, 1, 1, 1])
    q = question_summary(res, t1)
    assert q["settled"] == {**q["settled"], "n_yes": 1, "n_no": 6, "n_unresolved": 1}
    assert q["cannot_settle"]["n_yes"] == 3 and q["cannot_settle"]["n_from_x0"] == 2
    assert q["reaches"]["n_unresolved"] == 3
    lo, hi = wilson_interval(3, 5)
    assert (q["reaches"]["ci_low"], q["reaches"]["ci_high"]) == (lo, hi)
    with pytest.raises(ValueError, match="not the sweep's horizon"):
        question_summary(res, 11.0)  # finished samples end at 10 s
    # a certificate and an (inaccurate) trusted integration that disagree: unresolved, with a warning
    bad = res._replace(reach_bound=np.where(np.arange(8) == 0, 12.0, res.reach_bound))
    with pytest.warns(RuntimeWarning, match="both yes and no"):
        qb = question_summary(bad, t1)
    assert qb["reaches"]["n_inconsistent"] == 1 and qb["reaches"]["n_yes"] == 2


def test_sweep_rows_carry_the_certificates(sc1):
    p = sc1.params
    tau = np.asarray(p.target.tau)
    x0s = np.zeros((4, 12))
    x0s[:, :3] = tau + np.array([[0, 0, -0.3], [0, 0, -0.9], [0, 0, -3.0], [0, 0, -5.0]])
    res = lb.sweep(x0s, p, 2.0, settings=STIFF, chunk_size=4, progress=False)
    cert = lb.certify(x0s, p, t1=2.0)
    np.testing.assert_allclose(res.settle_bound_x0, cert.settle_time_bound, rtol=1e-12)
    np.testing.assert_allclose(res.reach_bound, cert.reach_time_bound, rtol=1e-12)
    assert np.all(res.settle_bound >= res.settle_bound_x0)
    # a start below the settled set's level rules out nothing, whatever its later L (review finding)
    assert float(cert.L0[0]) < float(cert.settled_level[0]) and res.settle_bound[0] == 0.0
    assert np.all(res.closest_bound <= res.final_distance + 1e-12) and not np.any(res.misses_target[:2])
    trapped0 = cert.L0 <= cert.trap_level
    np.testing.assert_array_equal(res.trapped_time == 0, trapped0)
    assert trapped0[0] and not trapped0[3]
    s = roa_summary(res, t1=2.0)
    assert s["questions"]["cannot_settle"]["n_from_x0"] == int(np.sum(cert.cannot_settle_by_t1))


def test_converged_needs_the_attitude_tolerance(sc1):
    p = sc1.params
    x0 = np.r_[np.asarray(p.target.tau), 0.0, 0.0, 0.0, np.zeros(6)]
    amax = float(p.limits.angle_max[0])
    ok = lb.simulate(np.r_[x0[:3], 0.4 * amax, x0[4:]], p, 0.01, solver="tsit5", n_save=3, settings=lb.Settings())
    tilted = lb.simulate(np.r_[x0[:3], 0.6 * amax, x0[4:]], p, 0.01, solver="tsit5", n_save=3, settings=lb.Settings())
    assert ok.label == "converged" and tilted.label == "not_converged"
    loose = lb.simulate(
        np.r_[x0[:3], 0.6 * amax, x0[4:]], p, 0.01, solver="tsit5", n_save=3, angle_tol_frac=0.7, settings=lb.Settings()
    )
    assert loose.label == "converged"
    with pytest.raises(ValueError, match="angle_tol_frac"):
        lb.simulate(x0, p, 0.01, angle_tol_frac=1.0, settings=lb.Settings())


def test_certify_cli_prints_and_writes_json(tmp_path, capsys):
    assert main(["certify", "--scenario", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "CANNOT be settled" in out and "linear modes" in out
    d = json.loads((tmp_path / "certificate.json").read_text())
    assert d["certificate"]["reach_time_bound"] == pytest.approx(89.0)
    assert len(d["modes"]["eigenvalues"]) == 12
