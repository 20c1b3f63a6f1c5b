"""The crossing solver (lbcs_jax.crossing, ``solver="sundman_dp5"``): order, agreement with diffrax,
and the target crossing checked against references that do not use it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mp_reference import integrate_vertical

import lbcs_jax as lb
from lbcs_jax import crossing
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.sweep import place

FORM = FORMULATIONS["barrier"]


def _benign_starts(n=3):
    """benchmarks/throughput.py's benign workload: δ3 = 100, at rest on the vertical through the target."""
    sc = lb.scenario(1, delta=(0.01, 0.05, 100.0, 2.0, 1.0, 5.0))
    x0s = place(np.zeros(12), ["z"], np.linspace(-0.9, 0.7, n)[:, None], sc.params)
    return sc.params, np.asarray(x0s)


def test_the_dp5_step_has_order_five_on_a_smooth_state():
    """Local error of one step ∝ h⁶: halving h divides it by ≈ 64 (planted: a wrong tableau entry fails)."""
    sc = lb.scenario(2)
    y0 = FORM.to_internal(jnp.asarray(sc.x0), sc.params)

    def field(y):
        k = crossing.sundman_rate(y, sc.params)
        return k * FORM.vector_field(y, sc.params), k

    f0, k0 = field(y0)

    def one(h):
        return step(y0, f0, k0, h)[0]

    def fine(h, n=32):
        y, f, k = y0, f0, k0
        for _ in range(n):
            y, f, k, _, _ = step(y, f, k, h / n)
        return y

    # the angle and velocity components (O(1)); measured 1.7e-10 → 2.5e-12 → 4.1e-14 overall, the
    # last at the rounding of e ≈ 85 m
    step = jax.jit(lambda y, f, k, h: crossing.dp5_step(field, y, f, k, h))
    errs = [float(jnp.max(jnp.abs((one(h) - fine(h))[3:]))) for h in (0.02, 0.01)]
    assert 50 < errs[0] / errs[1] < 80, errs


@pytest.mark.parametrize("tableau, lo, hi", [(crossing.DP5, 50, 140), (crossing.DP8, 380, 620)])
def test_each_pair_has_its_order_on_an_eccentric_kepler_orbit(tableau, lo, hi):
    """A smooth nonlinear problem with no relation to the model (planar Kepler, eccentricity 0.5, from
    pericentre): the local error of one step falls as h^(p+1) — ≈ 64 (DP5, measured 86–116 at
    h = 0.2 … 0.05) and ≈ 512 (DP8, 420–490) per halving; the embedded estimate as h^p. A wrong
    tableau entry breaks it (planted: DP8's stage-7 entry 3rd digit → ratio 60)."""

    def field(y):
        r3 = (y[0] ** 2 + y[1] ** 2) ** 1.5
        return jnp.stack([y[2], y[3], -y[0] / r3, -y[1] / r3]), 1.0 + 0.0 * y[0]

    y0 = jnp.array([0.5, 0.0, 0.0, np.sqrt(3.0)])
    f0, k0 = field(y0)
    step = jax.jit(lambda y, f, k, h: crossing.rk_step(tableau, field, y, f, k, h))

    def fine(h, n=16):
        y, f, k = y0, f0, k0
        for _ in range(n):
            y, f, k, _, _ = step(y, f, k, h / n)
        return y

    h = 0.1 if tableau is crossing.DP8 else 0.2
    err = [float(jnp.max(jnp.abs(step(y0, f0, k0, hh)[0] - fine(hh)))) for hh in (h, h / 2)]
    assert lo < err[0] / err[1] < hi, err
    est = [float(jnp.max(jnp.abs(step(y0, f0, k0, hh)[4]))) for hh in (h / 2, h / 4)]
    assert 0.5 * 2**tableau.order < est[0] / est[1] < 1.5 * 2**tableau.order, est
    # elapsed time of dz/ds = (F, 1): exactly h
    assert float(step(y0, f0, k0, h)[3]) == pytest.approx(h, rel=1e-14)


@pytest.mark.parametrize("solver", ["sundman_dp5", "sundman_dp8"])
def test_agrees_with_dopri8_on_the_benign_workload_and_labels_unchanged(solver):
    params, x0s = _benign_starts()
    tight = dict(rtol=1e-12, atol=1e-12, n_save=11, max_steps=2_000_000)
    for x0 in x0s:
        a = lb.simulate(
            x0,
            params,
            10.0,
            solver=solver,
            rtol=1e-11,
            atol=1e-11,
            n_save=11,
            max_steps=2_000_000,
            settings=lb.Settings(),
        )
        b = lb.simulate(x0, params, 10.0, solver="dopri8", **tight, settings=lb.Settings())
        assert a.label == b.label
        # saved states (interpolated in s at the exact times) and the end. The lateral motion that l
        # couples in through the crossing (up to 5e-4 m) is the sensitive part: DP5 1e-5 m apart at
        # rtol 1e-9, 3e-9 to 5e-8 m at 1e-11; DP8, with 4-6x fewer steps, converges more slowly there
        # (against Dopri8 at 1e-13 on the first start: 2.6e-6, 9.7e-7, 3.9e-7 m at rtol 1e-10, 1e-11,
        # 1e-12; DP5 9.4e-7, 4.4e-8, 5.9e-10; measured); the height to 1e-9 m.
        d = np.abs(np.asarray(a.xs)[:, :3] - np.asarray(b.xs)[:, :3])
        lateral = 2e-7 if solver == "sundman_dp5" else 2e-6
        assert np.max(d[:, 2]) < 2e-9 and np.max(d[:, :2]) < lateral, d.max(axis=0)
        assert float(a.t_end) == 10.0


def test_the_vertical_start_follows_the_mpmath_reference_to_300_s():
    """Table 1's height and speed, v = w = 0, l → 0: the explicit Sundman integration against the
    50-digit Taylor reference (studies/data/vertical_reference.json) through both crossings and the
    turn-around. Another method family (explicit RK against Taylor) and another clock."""
    import json

    import vertical_reference as vr

    ref = {r["t"]: float(r["e"]) for r in json.loads(vr.DATA.read_text())["rows"]}
    sc = lb.scenario(1, l=1e-8)
    x0 = np.asarray(sc.x0).copy()
    x0[6] = x0[7] = 0.0
    s = dict(solver="sundman_dp5", rtol=1e-11, atol=1e-11, n_save=31, max_steps=20_000_000)
    tr = lb.simulate(x0, sc.params, 300.0, **s, settings=lb.Settings())
    assert tr.label == "not_converged" and float(tr.max_L_rise) == 0.0
    ts, z = np.asarray(tr.ts), np.asarray(tr.xs)[:, 2] - 85.0
    for t, e in ref.items():
        i = np.flatnonzero(np.abs(ts - t) < 1e-9)
        if i.size:
            tol = 1e-9 * max(1.0, abs(e)) if t < 165 else 1e-4  # the turn-around ∝ rtol (test_arrival.py)
            assert abs(z[i[0]] - e) <= tol, (t, z[i[0]] - e)


@pytest.fixture(scope="module")
def near_crossing():
    """1 m below the target, u at its bound (1 − u = 1e-13), a lateral offset of 1 mm and 2 mm: the
    lateral motion oscillates ever faster into the crossing (docs/numerics.md, "The crossing")."""
    sc = lb.scenario(1)
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(sc.params.target.tau) + np.array([1e-3, -2e-3, -1.0])
    x0[8] = 1.0 - 1e-13
    tr = lb.simulate(
        x0,
        sc.params,
        2.0,
        solver="sundman_dp5",
        rtol=1e-6,
        atol=1e-9,
        n_save=21,
        max_steps=20_000_000,
        settings=lb.Settings(),
    )
    return sc.params, x0, tr


def test_the_crossing_is_integrated_and_the_vertical_channel_is_the_reduction(near_crossing):
    params, x0, tr = near_crossing
    assert tr.label == "not_converged", tr.label  # through the crossing at t ≈ 1 s, to t1 = 2 s
    L = np.asarray(tr.L)
    assert np.all(np.diff(L) <= 0)
    # the vertical reduction from the same (e, u), 30 digits: the lateral motion feeds back ≤ 1e-6
    out, _ = integrate_vertical(-1.0, 1.0 - 1e-13, lb.make_params(l=1e-12), [0.5, 1.5, 2.0], dps=30, order=20)
    ts, ys = np.asarray(tr.ts), np.asarray(tr.ys)
    for t, e, _, m in out:
        i = int(np.argmin(np.abs(ts - t)))
        assert abs(ys[i, 2] - float(e)) < 1e-9, t
        # the margin 1 − u/umax, which the crossing leaves symmetric (D3 ∝ G), to 1e-4 relative
        eta = ys[i, 8]
        one_minus_u = 2 * np.exp(-2 * eta) / (1 + np.exp(-2 * eta))
        assert one_minus_u == pytest.approx(float(m), rel=1e-4), t


def test_the_crossing_keeps_the_vertical_invariant(near_crossing):
    """With u at its bound, d(γ3 G/D3)/dt = −δ3 u² − (3 + B′) dG/dt, B′ the barrier sum without γ3/D3
    (docs/numerics.md): D3 ∝ G through the crossing. A solver that mishandles the ε-scale collapses
    D3 (seen with fixed absolute tolerances: D3/G fell by 10 orders), which this catches."""
    params, _, tr = near_crossing
    ys, ts = np.asarray(tr.ys), np.asarray(tr.ts)
    m = np.asarray(jax.vmap(FORM.margins, (0, None))(jnp.asarray(ys), params))
    gn = params.gains
    weights = np.concatenate([np.asarray(gn.xi), np.asarray(gn.gamma)])
    # B′ without γ1/D1, γ2/D2: with the lateral velocities at their bounds D1, D2 ∝ G, and their
    # ∫ γ/D dG ≈ 1.25 ln(G0/ε²) ≈ 70 per axis (1.4e-5 of L) is what the tolerance below leaves
    keep = np.array([1, 1, 1, 0, 0, 0, 1, 1, 1], bool)
    B_rest = np.sum((weights / m)[:, keep], axis=1)
    G = 0.5 * np.sum(ys[:, 0:3] ** 2, axis=1) + float(gn.eps) ** 2
    u = np.asarray(tr.xs)[:, 8]

    def integral(rate):  # trapezoid from t0
        return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(ts))])

    dG = np.concatenate([[0.0], np.cumsum(0.5 * (3 + B_rest[1:] + 3 + B_rest[:-1]) * np.diff(G))])
    level = float(gn.gamma[2]) * G / m[:, 5] + dG + float(gn.delta[2]) * integral(u**2)
    # measured 6.5e-5 without the B′ term
    assert np.max(np.abs(level / level[0] - 1)) < 3e-5, np.max(np.abs(level / level[0] - 1))


def test_crossing_solver_settings_partner_and_sweep():
    with pytest.raises(ValueError, match="needs error coordinates"):
        lb.simulate(
            np.zeros(12),
            lb.scenario(1).params,
            1.0,
            solver="sundman_dp5",
            formulation="natural",
            settings=lb.Settings(),
        )
    s = lb.Settings(solver="sundman_dp5", rtol=1e-8, atol=1e-9)
    from lbcs_jax.simulate import verification_partner

    p = verification_partner(s)
    assert p.solver == "sundman_dp5" and p.rtol == pytest.approx(1e-9)
    assert p.max_steps == 2 * s.max_steps  # 10× tighter costs ≈ 2× the steps in the relay
    assert verification_partner(s._replace(solver="sundman_dp8")).solver == "sundman_dp5"
    params, x0s = _benign_starts(2)
    s = s._replace(n_save=5, max_steps=1_000_000)
    res = lb.sweep(x0s, params, 2.0, settings=s, lanes=8, chunk_size=2, progress=False)
    for k, x0 in enumerate(x0s):  # batched (crossing_lanes, 2 lanes) = looped, to the rounding of fused code
        tr = lb.simulate(x0, params, 2.0, settings=s)
        assert res.label[k] == tr.label
        assert float(res.final_distance[k]) == pytest.approx(float(tr.final_distance), rel=1e-9)
