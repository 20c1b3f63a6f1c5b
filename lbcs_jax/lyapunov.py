"""Attractive and repulsive potentials, eqs. (7)–(19), and the Lyapunov-like function (20)–(21).

All functions take a state ``x`` (12,) in the order of eq. (5) and :class:`~lbcs_jax.Params`
and return scalars (or the stated shape). Units: m² for V1, V2, G; (m/s)² mixed with
(rad/s)² for V3 — the paper adds quantities of different units, as printed.
"""

import jax
import jax.numpy as jnp

from .elementary import sincos
from .params import Params


def target_error(x: jax.Array, params: Params) -> jax.Array:
    """Position error (x − τ1, y − τ2, z − τ3) of eq. (7), shape (3,), m."""
    return x[0:3] - params.target.tau


def target_attraction(x: jax.Array, params: Params) -> jax.Array:
    """V1 of eq. (7): half the squared distance to the target centre, m²."""
    e = target_error(x, params)
    return 0.5 * jnp.sum(e * e)


def angle_trig(angles: jax.Array):
    """cos a, sin a and sin²(a/2) of the angles (φ, θ, ψ).

    Why polynomials (:func:`~lbcs_jax.elementary.sincos`): XLA:CPU copies these values into every
    kernel of the vector field that reads them (``optimization_barrier`` does not stop it), and its
    own float64 sine and cosine cost ≈ 4 ns per element (docs/performance.md). sin²(a/2) is
    sin²a/(2(1 + cos a)) where cos a ≥ 0 and (1 − cos a)/2 elsewhere: neither cancels.

    Returns:
        (cos, sin, sin²(·/2)) of ``angles`` (3,), shape (3,) each.
    """
    s, c = sincos(angles)
    # max(c, 0): the branch not taken stays finite, or its gradient (0·inf) would be NaN at |a| = π
    h = jnp.where(c >= 0, s * s / (2.0 * (1.0 + jnp.maximum(c, 0.0))), 0.5 * (1.0 - c))
    return jax.lax.optimization_barrier((c, s, h))  # kept as before; XLA:CPU drops it before fusion


def arms_from_error(e: jax.Array, angles: jax.Array, l) -> jax.Array:
    """The six bracketed terms of V2, eq. (8), from the position error e (3,) and angles (3,).

    Endpoint 1 is ``(x, y, z) + l R_r e1`` compared with (τ4, τ5, τ6) = (τ1 + l, τ2, τ3);
    endpoint 4 is ``(x, y, z) + l R_r e2`` compared with (τ7, τ8, τ9) = (τ1, τ2 + l, τ3).
    They are written as error plus ``l·(R_r e_k − e_k)`` with ``cos a − 1 = −2 sin²(a/2)``,
    which is the printed expression rearranged so that the small arms near the level
    posture keep their relative precision.

    Returns:
        shape (6,), m.
    """
    c, s, hh = angle_trig(angles)
    cf, ct, cp = c[0], c[1], c[2]
    sf, st, sp = s[0], s[1], s[2]
    hf, ht, hp = hh[0], hh[1], hh[2]
    ct_cp_m1 = -2.0 * ht * cp - 2.0 * hp  # cθ cψ − 1
    cf_cp_m1 = -2.0 * hf * cp - 2.0 * hp  # cφ cψ − 1
    return jnp.stack(
        [
            e[0] + l * ct_cp_m1,  # x + l cθ cψ − τ4
            e[1] + l * ct * sp,  # y + l cθ sψ − τ5
            e[2] - l * st,  # z − l sθ − τ6
            e[0] + l * (sf * st * cp - cf * sp),  # x + l sφ sθ cψ − l cφ sψ − τ7
            e[1] + l * (cf_cp_m1 + sf * st * sp),  # y + l cφ cψ + l sφ sθ sψ − τ8
            e[2] + l * sf * ct,  # z + l sφ cθ − τ9
        ]
    )


def posture_arms(x: jax.Array, params: Params) -> jax.Array:
    """The six bracketed terms of V2, eq. (8), at state ``x``, shape (6,), m (see :func:`arms_from_error`)."""
    return arms_from_error(target_error(x, params), x[3:6], params.physical.l)


def posture_stabilisation(x: jax.Array, params: Params) -> jax.Array:
    """V2 of eq. (8): keeps the endpoints 1 and 4 level and on target, m²."""
    a = posture_arms(x, params)
    return 0.5 * jnp.sum(a * a)


def velocity_attraction(x: jax.Array, params: Params) -> jax.Array:
    """V3 of eq. (9): half the sum of squared translational and angular velocities."""
    vel = x[6:12]
    return 0.5 * jnp.sum(vel * vel)


def attractive_potential(x: jax.Array, params: Params) -> jax.Array:
    """V of eq. (10): V1 + V2 + V3."""
    return target_attraction(x, params) + posture_stabilisation(x, params) + velocity_attraction(x, params)


def angle_barriers(x: jax.Array, params: Params) -> jax.Array:
    """S1, S2, S3 of eqs. (11)–(13): ½(amax − a)(amax + a) for a = φ, θ, ψ, shape (3,), rad².

    Positive exactly on the artificial obstacles' complements |a| < amax. The factored
    form is kept: amax − a is exact near the bound (Sterbenz), amax² − a² is not.
    """
    amax = params.limits.angle_max
    a = x[3:6]
    return 0.5 * (amax - a) * (amax + a)


def velocity_barriers(x: jax.Array, params: Params) -> jax.Array:
    """D1..D6 of eqs. (14)–(19): ½(vmax − v)(vmax + v) for v, w, u, q, p, r, shape (6,)."""
    vmax = params.limits.vel_max
    vel = x[6:12]
    return 0.5 * (vmax - vel) * (vmax + vel)


def auxiliary(x: jax.Array, params: Params) -> jax.Array:
    """G of eq. (21): V1 + ε², m²."""
    return target_attraction(x, params) + params.gains.eps**2


def barrier_sum(x: jax.Array, params: Params) -> jax.Array:
    """Σ ξ_s/S_s + Σ γ_d/D_d, the bracket of eq. (20)."""
    gn = params.gains
    return jnp.sum(gn.xi / angle_barriers(x, params)) + jnp.sum(gn.gamma / velocity_barriers(x, params))


def lyapunov_from_parts(e, angles, vel, S, D, params: Params) -> jax.Array:
    """L of eq. (20) from the position error e (3,), angles (3,), velocities (6,) and the
    margins S (3,), D (6,) given separately, so that a formulation that knows the margins
    more precisely than ``vmax − v`` can supply them."""
    gn = params.gains
    a = arms_from_error(e, angles, params.physical.l)
    V1 = 0.5 * jnp.sum(e * e)
    V = V1 + 0.5 * jnp.sum(a * a) + 0.5 * jnp.sum(vel * vel)
    return V + (V1 + gn.eps**2) * (jnp.sum(gn.xi / S) + jnp.sum(gn.gamma / D))


def lyapunov(x: jax.Array, params: Params) -> jax.Array:
    """The Lyapunov-like function L of eq. (20): V + G·(Σ ξ_s/S_s + Σ γ_d/D_d).

    Positive on D(L); meaningful only there (outside, some S_s or D_d ≤ 0).
    """
    return attractive_potential(x, params) + auxiliary(x, params) * barrier_sum(x, params)


def domain_margins(x: jax.Array, params: Params) -> jax.Array:
    """(S1, S2, S3, D1, …, D6) of eqs. (11)–(19), shape (9,): x ∈ D(L) (section IV-A) iff all are > 0."""
    return jnp.concatenate([angle_barriers(x, params), velocity_barriers(x, params)])


def in_domain(x: jax.Array, params: Params) -> jax.Array:
    """Whether ``x`` lies in D(L) (section IV-A), boolean scalar."""
    return jnp.all(domain_margins(x, params) > 0)


def lyapunov_rate(x: jax.Array, params: Params) -> jax.Array:
    """L̇ predicted by eq. (29): −Σ δ_i (velocity_i)²; the closed loop must reproduce it."""
    vel = x[6:12]
    return -jnp.sum(params.gains.delta * vel * vel)


lyapunov_grad = jax.grad(lyapunov)
"""∇L by automatic differentiation, shape (12,); used to check the hand-written partials."""
