"""lbcs_jax.elementary against mpmath (an independent, extended-precision reference), and the
checks planted errors must fail."""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

from lbcs_jax import elementary
from lbcs_jax.elementary import TANH_SMALL, TANH_TAYLOR, sincos, tanh_from_exp
from lbcs_jax.lyapunov import angle_trig


def _ulps(got, ref):
    """|got − ref| in units of the last place of ref (ref as float64); 0 where both are 0."""
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(np.float64).tiny))


def _angles(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    near = np.concatenate([k * np.pi / 4 + rng.normal(0, 1e-6, 20) for k in range(-8, 9)])
    tiny = np.concatenate([10.0 ** rng.uniform(-300, -1, 100), -(10.0 ** rng.uniform(-300, -1, 100))])
    return np.concatenate([rng.uniform(-2 * np.pi, 2 * np.pi, n), near, tiny, [0.0, -0.0, np.pi, -np.pi / 2]])


_ZEROS = np.array([np.pi, -np.pi, np.pi / 2, 3 * np.pi / 2, 2 * np.pi, -np.pi / 2])


def _mp(f, x):
    with mpmath.workprec(160):  # a context: other tests read mpmath's global precision
        return np.array([float(f(mpmath.mpf(float(v)))) for v in x])


def _sincos_errors(x):
    """Against mpmath: the max ulp error of sin and of cos where the value is not within 1e-14 of
    0, the max absolute error of both, and the max absolute error of the smaller one at the zeros
    of sin and cos in [−π, 2π]."""
    # (this metric, ≤ 1 ulp, does not tell fdlibm's cosine correction term ((1 − w) − hz) from its
    # absence: both are within 1 ulp; the term is kept as fdlibm has it, untested on its own)
    s, c = map(np.asarray, jax.jit(lambda v: sincos(v))(jnp.asarray(x)))  # traced anew: patches apply
    rs, rc = _mp(mpmath.sin, x), _mp(mpmath.cos, x)
    ulp = max(_ulps(s, rs)[np.abs(rs) > 1e-14].max(), _ulps(c, rc)[np.abs(rc) > 1e-14].max())
    abs_err = max(np.max(np.abs(s - rs)), np.max(np.abs(c - rc)))
    zs, zc = map(np.asarray, jax.jit(lambda v: sincos(v))(jnp.asarray(_ZEROS)))
    rzs, rzc = _mp(mpmath.sin, _ZEROS), _mp(mpmath.cos, _ZEROS)
    at_zero = np.where(np.abs(rzs) < np.abs(rzc), np.abs(zs - rzs), np.abs(zc - rzc)).max()
    return ulp, abs_err, at_zero


def _sincos_ok(errors):
    ulp, abs_err, at_zero = errors
    return ulp <= 1.0 and abs_err < 2.3e-16 and at_zero < 1e-30


def test_sincos_is_within_one_ulp_of_mpmath_and_below_1e30_at_its_zeros():
    errors = _sincos_errors(_angles())
    assert _sincos_ok(errors), errors


@pytest.mark.parametrize(
    "name, rel", [("_S3", 1e-6), ("_S6", 1e-3), ("_C2", 1e-6), ("_C6", 1e-3), ("_PIO2_2", 1e-6), ("_PIO2_3", 1e-6)]
)
def test_the_sincos_check_catches_a_wrong_coefficient(monkeypatch, name, rel):
    # rel: about the smallest change that moves a result by more than an ulp (S6, C6 weigh r^13, r^14)
    monkeypatch.setattr(elementary, name, getattr(elementary, name) * (1 + rel))
    assert not _sincos_ok(_sincos_errors(_angles(300)))


def test_sincos_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-3.0, 3.0, 41)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(x), rtol=0, atol=3e-16)
    np.testing.assert_allclose(dc, -np.sin(x), rtol=0, atol=3e-16)
    # forward mode (what tuning uses), through vmap
    _, t = jax.jvp(jax.vmap(lambda v: sincos(v)[0]), (x,), (jnp.ones_like(x),))
    np.testing.assert_allclose(t, np.cos(x), rtol=0, atol=3e-16)


@mpmath.workprec(160)
def test_tanh_taylor_coefficients_are_the_bernoulli_series():
    for n, c in enumerate(TANH_TAYLOR, start=1):
        exact = mpmath.mpf(2) ** (2 * n) * (mpmath.mpf(2) ** (2 * n) - 1) * mpmath.bernoulli(2 * n)
        assert c == float(exact / mpmath.factorial(2 * n))
    x = mpmath.mpf(TANH_SMALL)  # the series' truncation at the switch, relative
    series = sum(mpmath.mpf(c) * x ** (2 * i + 1) for i, c in enumerate(TANH_TAYLOR))
    assert abs(series / mpmath.tanh(x) - 1) < 1e-17


def _tanh_error(eta):
    eta = jnp.asarray(eta)
    got = jax.jit(lambda e: tanh_from_exp(e, jnp.exp(-2.0 * jnp.abs(e))))(eta)
    return _ulps(got, _mp(mpmath.tanh, np.asarray(eta))).max()


def _etas(seed=1):
    rng = np.random.default_rng(seed)
    # dense just past the switch, where m's error is amplified most (a sparse sample missed 4-5 ulp there)
    mag = np.concatenate(
        [10.0 ** rng.uniform(-300, 1.6, 1500), rng.uniform(0.05, 1.5, 3000), rng.uniform(0.125, 0.25, 20000)]
    )
    mag = np.concatenate([mag, [TANH_SMALL, 0.0]])
    mag = np.concatenate([mag, np.nextafter(TANH_SMALL, 0.0, dtype=np.float64)[None]])
    return np.concatenate([mag, -mag])


def test_tanh_from_exp_is_within_6_ulp_of_mpmath():
    assert _tanh_error(_etas()) <= 6.0


def test_tanh_from_exp_at_the_edges():
    eta = jnp.array([0.0, 40.0, -40.0, jnp.inf, -jnp.inf, jnp.nan])
    got = tanh_from_exp(eta, jnp.exp(-2.0 * jnp.abs(eta)))
    np.testing.assert_array_equal(np.asarray(got[:5]), [0.0, 1.0, -1.0, 1.0, -1.0])
    assert np.isnan(got[5])


@pytest.mark.parametrize("change", ["coefficient", "low", "high"])
def test_the_tanh_check_catches_a_planted_error(monkeypatch, change):
    if change == "coefficient":
        wrong = list(TANH_TAYLOR)
        wrong[3] *= 1 + 1e-6
        monkeypatch.setattr(elementary, "TANH_TAYLOR", tuple(wrong))
    elif change == "low":  # (1 − m) where it cancels
        monkeypatch.setattr(elementary, "TANH_SMALL", 1e-3)
    else:  # the series where it has not converged
        monkeypatch.setattr(elementary, "TANH_SMALL", 0.5)
    assert _tanh_error(_etas()) > 6.0


def test_angle_trig_against_mpmath():
    rng = np.random.default_rng(2)
    a = np.concatenate(
        [rng.uniform(-np.pi, np.pi, 300), 10.0 ** rng.uniform(-150, 0, 60), [0.0, np.pi / 2 - 1e-9, 1.0]]
    )
    a = np.concatenate([a, -a])
    c, s, h = jax.jit(jax.vmap(angle_trig))(jnp.asarray(a.reshape(-1, 3)))
    rh = _mp(lambda v: mpmath.sin(v / 2) ** 2, a)
    assert (
        _ulps(np.ravel(h), rh).max() <= 4.0
    )  # sin²(a/2) keeps its digits for tiny a (above 1e-150: squares stay normal)
    rc = _mp(mpmath.cos, a)
    assert np.max(np.abs(np.ravel(c) - rc)) <= 2.3e-16
    assert np.max(np.abs(np.ravel(s) - _mp(mpmath.sin, a))) <= 2.3e-16


def test_angle_trig_gradients_are_finite_and_right_up_to_pi():
    # d/da sin²(a/2) = sin(a)/2; the branch not taken must not turn the gradient into NaN (at |a| = π)
    a = jnp.array([np.pi, -np.pi, np.pi - 1e-9, 0.0, 1e-300, 2.0, -2.5])
    g = jax.vmap(jax.grad(lambda v: angle_trig(jnp.stack([v, 0.0, 0.0]))[2][0]))(a)
    np.testing.assert_allclose(g, np.sin(np.asarray(a)) / 2, rtol=1e-15, atol=1e-16)


def test_tanh_from_exp_gradient_is_finite_and_right_everywhere():
    # finite up to 1e19 (beyond, the series not taken overflows: outside D(L), documented)
    eta = jnp.array([0.0, -0.0, 1e-300, 0.1, 0.3, TANH_SMALL, 2.0, -30.0, 400.0, 1e19, -1e19])
    g = jax.vmap(jax.grad(lambda e: tanh_from_exp(e, jnp.exp(-2.0 * jnp.abs(e)))))(eta)
    with np.errstate(over="ignore"):  # cosh(1e300) = inf: sech² = 0
        expected = 1.0 / np.cosh(np.asarray(eta)) ** 2
    np.testing.assert_allclose(g, expected, rtol=1e-14, atol=0)
