"""The barrier formulation against the natural one, against the chain rule, and against an
extended-precision (mpmath) reference through a target arrival at the velocity bound."""

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest
from conftest import random_states
from mp_reference import integrate_vertical

import lbcs_jax as lb
from lbcs_jax.formulation import FORMULATIONS, from_barrier, sech2, to_barrier

F = FORMULATIONS["barrier"]


@pytest.mark.parametrize("which", [1, 2])
def test_barrier_vector_field_is_the_chain_rule_of_eq31(which):
    p = lb.scenario(which).params
    vmax = np.asarray(p.limits.vel_max)
    for x in random_states(p, 40, seed=30 + which, vel_frac=0.99):
        y = to_barrier(x, p)
        np.testing.assert_allclose(np.asarray(from_barrier(y, p)), x, rtol=1e-13, atol=1e-13)
        xd = np.asarray(lb.paper.closed_loop(x, p))
        yd = np.asarray(F.vector_field(y, p))
        np.testing.assert_allclose(yd[:6], xd[:6], rtol=1e-13)
        # η = artanh(v/vmax) ⇒ η̇ = v̇ / (vmax (1 − (v/vmax)²)).
        eta_dot = xd[6:] / (vmax * (1 - (x[6:] / vmax) ** 2))
        np.testing.assert_allclose(yd[6:], eta_dot, rtol=1e-9)
        assert float(F.lyapunov(y, p)) == pytest.approx(float(lb.paper.lyapunov(x, p)), rel=1e-13)
        np.testing.assert_allclose(np.asarray(F.margins(y, p)), np.asarray(lb.paper.domain_margins(x, p)), rtol=1e-9)


def test_barrier_margins_keep_their_digits_where_natural_ones_cannot():
    # At η = 20, 1 − tanh η ≈ 8.5e-18: vmax − v is 0 in float64, the barrier margin is exact.
    eta = jnp.array([0.0, 1.0, 20.0, 60.0, -60.0])
    got = np.asarray(sech2(eta))
    with mp.workdps(40):
        ref = [float(mp.sech(mp.mpf(float(v))) ** 2) for v in eta]
    np.testing.assert_allclose(got, ref, rtol=1e-14)
    v = float(jnp.tanh(20.0))
    assert 1.0 - v == 0.0 and got[2] > 1e-17


def test_lyapunov_identity_holds_in_barrier_coordinates(sc1):
    p = sc1.params
    for x in random_states(p, 20, seed=41):
        y = to_barrier(x, p)
        ldot = float(jnp.dot(jax.grad(F.lyapunov)(y, p), F.vector_field(y, p)))
        expect = float(lb.paper.lyapunov_rate(x, p))
        assert ldot == pytest.approx(expect, rel=1e-8)


@pytest.mark.parametrize("which, t1", [(1, 40.0), (2, 60.0)])
def test_two_formulations_agree_before_the_arrival(which, t1):
    # Natural coordinates are still accurate here (1 − u/umax > 1e-11); both must agree to
    # 1e-6 relative in position (the bar).
    sc = lb.scenario(which)
    s = dict(solver="tsit5", rtol=1e-10, atol=1e-12, n_save=41, max_steps=400_000)
    a = lb.simulate(sc.x0, sc.params, t1, formulation="natural", **s, settings=lb.Settings())
    b = lb.simulate(sc.x0, sc.params, t1, formulation="barrier", **s, settings=lb.Settings())
    assert a.label == b.label == "not_converged"
    pa, pb = np.asarray(a.xs)[:, :3], np.asarray(b.xs)[:, :3]
    scale = np.maximum(np.linalg.norm(pa, axis=1), 1.0)
    assert np.max(np.linalg.norm(pa - pb, axis=1) / scale) <= 1e-6


# ---- extended-precision reference: the vertical sub-system ------------------------------
# With l → 0 (l = 1e-12 here), x = y = 0, level attitude and v = w = q = p = r = 0 the closed
# loop reduces exactly to (e, u) (see studies/mp_reference.py). From 5 m below the target at
# rest, u runs to its bound within milliseconds, hugs it (1 − u/umax ≈ 4e-18 at the
# crossing, t ≈ 5.000167 s), flies through the target without braking and comes back
# against the lower bound: a target arrival at the velocity bound, computed at 30 digits.
T_REF = (0.5, 2.0, 4.0, 4.9, 5.0, 5.1, 6.0, 7.0, 8.0)


@pytest.fixture(scope="module")
def vertical_reference():
    p = lb.make_params(l=1e-12)
    out, _ = integrate_vertical(-5.0, 0.0, p, T_REF, dps=30, order=20)
    return p, out


def _one_minus_u(eta):
    # 1 − tanh η = 2m/(1 + m), m = exp(−2η), exact for η > 0.
    m = np.exp(-2.0 * eta)
    return 2 * m / (1 + m)


def test_barrier_default_matches_the_mpmath_reference_through_arrival(vertical_reference):
    p, ref = vertical_reference
    x0 = np.zeros(12)
    x0[2] = float(p.target.tau[2]) - 5.0
    tr = lb.simulate(
        x0, p, 8.0, n_save=81, settings=lb.Settings()
    )  # Settings' defaults: barrier, the crossing solver, rtol 1e-8
    assert tr.label == "not_converged"  # it is still swinging between the bounds at t = 8 s
    ts, ys = np.asarray(tr.ts), np.asarray(tr.ys)
    L = np.asarray(tr.L)
    assert np.max(np.diff(L) / L[:-1]) <= 1e-9  # non-increasing through the arrival
    for t, e_ref, u_ref, m_ref in ref:
        i = int(np.argmin(np.abs(ts - t)))
        assert abs(ts[i] - t) < 1e-12
        # Through the crossing: 1e-9 m + 1e-6 relative. The turn-around against the bound at
        # t ≈ 7.03 s (u: +umax → −umax within ms) costs accuracy in proportion to rtol
        # (measured: 8e-6 relative at rtol 1e-10, 8.5e-8 at rtol 1e-12): 2e-5 after it.
        tol = 1e-9 + 1e-6 * abs(float(e_ref)) if t <= 7.0 else 2e-5 * abs(float(e_ref))
        assert abs(ys[i, 2] - float(e_ref)) <= tol, t
        if float(u_ref) > 0 and float(m_ref) > 1e-16:
            # the margin itself, to 0.1 %: natural coordinates have no digit of it left
            assert _one_minus_u(ys[i, 8]) == pytest.approx(float(m_ref), rel=1e-3), t
    assert float(ref[4][3]) < 1e-17  # the reference does pass the target at the bound


def test_natural_coordinates_fail_that_reference_honestly(vertical_reference):
    p, _ = vertical_reference
    x0 = np.zeros(12)
    x0[2] = float(p.target.tau[2]) - 5.0
    tr = lb.simulate(
        x0, p, 8.0, n_save=81, formulation="natural", solver="tsit5", rtol=1e-10, atol=1e-12, settings=lb.Settings()
    )
    assert tr.label in ("left_domain", "max_steps", "lyapunov_increase")
    # At atol 1e-10 the same run passes every check and says `converged` 1e-4 m from the target at
    # 8 s, where the true state is 1 m past it at the speed bound: a wrong answer that only a second
    # integration reveals. verify=True (Kvaerno5 at 10x tighter) parts from it after the crossing.
    loose = dict(n_save=81, formulation="natural", solver="tsit5", rtol=1e-10, atol=1e-10)
    assert lb.simulate(x0, p, 8.0, **loose, settings=lb.Settings()).label == "converged"
    checked = lb.simulate(x0, p, 8.0, **loose, verify=True, settings=lb.Settings())
    assert checked.label == "unresolved" and 5.0 < float(checked.parted_at) < 5.5


@pytest.mark.parametrize("name", ["natural", "barrier"])
def test_inputs_from_accelerations_equal_printed_eq30(name):
    from lbcs_jax.model import inputs_for_accelerations

    form = FORMULATIONS[name]
    p = lb.scenario(2).params
    xs = random_states(p, 20, seed=50, tilt=0.6)
    xs[:, 3:6] = np.sign(xs[:, 3:6]) * np.maximum(np.abs(xs[:, 3:6]), 0.05)
    for x in xs:
        y = form.to_internal(x, p)
        U, ok = inputs_for_accelerations(x, form.accelerations(y, p), p)
        assert bool(jnp.all(ok))
        np.testing.assert_allclose(np.asarray(U), np.asarray(lb.paper.controls(x, p)), rtol=1e-9)
    x0 = lb.scenario(1).x0
    _, ok = inputs_for_accelerations(x0, form.accelerations(form.to_internal(x0, p), p), p)
    assert ok.tolist() == [False, False, True, True, True, True]
