"""sin, cos and tanh for the vector field, as polynomials: what XLA:CPU's float64 versions cost.

Why: XLA:CPU's float64 ``sin``/``cos`` are expensive and XLA copies a producer into every kernel
that reads it (``jax.lax.optimization_barrier`` is removed before fusion), so the nine trigonometric
values and six ``tanh`` of one field evaluation were computed several times over. As polynomials (a
few multiply-adds each) the copies cost little, and a lane-step takes about half the time
(docs/performance.md, "Where the speed comes from").

Accuracy (tests/test_elementary.py, against mpmath): :func:`sincos` within 1 ulp of the true values
for |x| ≤ 2π except next to the zeros of sin and cos, where the error is below 1e-30 in absolute
terms (a 119-bit π/2; this jaxlib's ``jnp.sin`` and ``jnp.cos``: 1 ulp, and correctly rounded more
often); :func:`tanh_from_exp` within 6 ulp for every finite η, the worst just past its switch at
|η| = 1/8 where the error of ``exp`` is amplified 3.9× (this jaxlib's ``jnp.tanh``: 3 ulp; 2 % of the
points in [1/8, 1/4] above 2 ulp, 0.1 % above 3). Relative precision for the smallest η is the point:
(1 − m)/(1 + m) alone rounds tanh of η < 1e-17 to 0.

The sine and cosine kernels are those of fdlibm (``k_sin.c``, ``k_cos.c``, as in musl), reduced by
a three-part π/2 (``e_rem_pio2.c``), under this notice:

    Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
    Developed at SunSoft, a Sun Microsystems, Inc. business.
    Permission to use, copy, modify, and distribute this software is freely granted,
    provided that this notice is preserved.
"""

import jax
import jax.numpy as jnp

# fdlibm's minimax coefficients on [-π/4, π/4] (k_sin.c S1..S6, k_cos.c C1..C6)
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
# π/2 as three parts of 33, 33 and 53 bits (e_rem_pio2.c pio2_1, pio2_2, pio2_3): k·P1 and k·P2 are
# exact for |k| < 2^20 (k·P3 rounds, harmlessly), and the sum leaves 8.5e-32 of π/2 out
_PIO2_1, _PIO2_2, _PIO2_3 = 1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624871116645580e-21
_INV_PIO2 = 6.36619772367581382433e-01  # 2/π

# tanh's Taylor coefficients 2^2n (2^2n − 1) B_2n / (2n)!, n = 1..9 (tests recompute them with mpmath);
# nine terms reach 3e-19 relative for |η| < 1/8. (A switch at 1/2, with 18 terms, halves the error
# just past it, where m's is amplified 3.9×, but costs 1.3× per lane-step: XLA copies the series too.)
TANH_TAYLOR = (
    1.0,
    -0.3333333333333333,
    0.13333333333333333,
    -0.05396825396825397,
    0.021869488536155203,
    -0.008863235529902197,
    0.003592128036572481,
    -0.0014558343870513183,
    0.000590027440945586,
)
TANH_SMALL = 0.125
"""|η| below which :func:`tanh_from_exp` uses the Taylor series (above it, 1 − m has no cancellation)."""


def _kernel_sin(r):
    z = r * r
    w = z * z
    tail = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    return r + z * r * (_S1 + z * tail)


def _kernel_cos(r):
    z = r * r
    w = z * z
    tail = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    one_minus = 1.0 - hz
    return one_minus + (((1.0 - one_minus) - hz) + z * tail)


@jax.custom_jvp
def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)`` of float64 ``x`` (any shape), elementwise.

    Args:
        x: angles, rad; accurate as stated in the module docstring for |x| ≤ 2π, less so up to
            2^20·π/2, and wrong (finite) beyond: the reduction is for the angles of D(L), not a libm.
            sin(−0.0) is +0.0.

    Returns:
        ``(sin, cos)``, each of x's shape.
    """
    k = jnp.round(x * _INV_PIO2)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    s, c = _kernel_sin(r), _kernel_cos(r)
    q = k.astype(jnp.int64) & 3  # the quadrant: x = r + qπ/2 (mod 2π)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def tanh_from_exp(eta: jax.Array, m: jax.Array) -> jax.Array:
    """tanh η from ``m = exp(−2|η|)`` (which the velocity margins need anyway), elementwise.

    ``sign(η)(1 − m)/(1 + m)`` for |η| ≥ :data:`TANH_SMALL`, where m ≤ e^{−1/4} leaves 1 − m without
    cancellation (m's error enters at most 3.9×); the Taylor series below it (relative precision for
    the smallest η, where 1 − m would round to 0). The reverse-mode gradient is NaN for |η| ≥ 1e20
    (the series, not taken there, overflows): outside D(L), whose margins D underflow to 0 past
    |η| ≈ 372.

    Args:
        eta: float64, any shape.
        m: ``exp(−2|eta|)``, eta's shape.

    Returns:
        tanh η, eta's shape.
    """
    z = eta * eta
    p = TANH_TAYLOR[-1]
    for c in TANH_TAYLOR[-2::-1]:
        p = c + z * p
    return jnp.where(jnp.abs(eta) < TANH_SMALL, eta * p, jnp.sign(eta) * (1.0 - m) / (1.0 + m))
