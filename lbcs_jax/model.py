"""The quadrotor plant of the paper: rotation matrices (1)–(2) and the ODE system (6).

State ``x`` (12,) in the order of eq. (5): ``(x, y, z, φ, θ, ψ, v, w, u, q, p, r)``.
"""

import jax
import jax.numpy as jnp

from .elementary import sincos
from .params import Params


def rotation_matrix(angles: jax.Array) -> jax.Array:
    """Body-to-earth rotation matrix R_r of eq. (1).

    Args:
        angles: (φ, θ, ψ) roll, pitch, yaw in rad, shape (3,).

    Returns:
        R_r, shape (3, 3).
    """
    phi, theta, psi = angles[0], angles[1], angles[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def transformation_matrix(angles: jax.Array) -> jax.Array:
    """Transformation matrix R_t of eq. (2), as printed.

    The paper defines it but does not use it: eq. (6) integrates the Euler angles with
    φ̇ = q, θ̇ = p, ψ̇ = r directly. Note the printed entry (2, 3) is cθ·sψ where the
    usual Euler-rate matrix has sφ·cθ (docs/paper-notes.md); we return the printed form.

    Args:
        angles: (φ, θ, ψ) in rad, shape (3,).

    Returns:
        R_t, shape (3, 3).
    """
    phi, theta, psi = angles[0], angles[1], angles[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    sp = jnp.sin(psi)
    one, zero = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.array([[one, zero, -st], [zero, cf, ct * sp], [zero, -sf, cf * ct]])


def thrust_directions(angles: jax.Array) -> jax.Array:
    """The three direction factors multiplying U1x, U1y, U1z in eq. (6).

    ``(cφ sθ cψ + sφ sψ, cφ sθ sψ − sφ cψ, cφ cθ)`` — the third column of R_r.

    Args:
        angles: (φ, θ, ψ) in rad, shape (3,).

    Returns:
        shape (3,), dimensionless.
    """
    # polynomial sin and cos: this sits in the physical formulation's vector field (elementary.py: why)
    s, c = sincos(angles)
    cf, ct, cp = c[0], c[1], c[2]
    sf, st, sp = s[0], s[1], s[2]
    return jnp.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct])


def plant(x: jax.Array, U: jax.Array, params: Params) -> jax.Array:
    """Right-hand side of the quadrotor model with decoupled thrust, eq. (6).

    Args:
        x: state (12,) in the order of eq. (5), SI units.
        U: virtual inputs (U1x, U1y, U1z, U2, U3, U4), shape (6,): forces in N for the
            first five (U2, U3 enter multiplied by l), torque in N m for U4.
        params: :class:`~lbcs_jax.Params`; uses ``physical`` only.

    Returns:
        ẋ, shape (12,).
    """
    ph = params.physical
    k = ph.kappa
    vel = x[6:9]
    rates = x[9:12]
    dirs = thrust_directions(x[3:6])
    trans = U[0:3] * dirs / ph.m - k[0:3] * vel / ph.m - jnp.stack([0.0, 0.0, ph.g])
    rot = jnp.stack(
        [
            ph.l / ph.Ix * U[3] - ph.l * k[3] * rates[0] / ph.Ix,
            ph.l / ph.Iy * U[4] - ph.l * k[4] * rates[1] / ph.Iy,
            U[5] / ph.Iz - k[5] * rates[2] / ph.Iz,
        ]
    )
    return jnp.concatenate([vel, rates, trans, rot])


def inputs_for_accelerations(x: jax.Array, acc: jax.Array, params: Params, *, rel_tol: float = 1e-9):
    """Invert eq. (6): the virtual inputs that produce accelerations ``acc`` at state ``x``.

    With ``acc`` = the closed-loop accelerations this is eq. (30) rearranged
    (U1x = (m v̇ + κ1 v)/(cφ sθ cψ + sφ sψ), …, U4 = Iz ṙ + κ6 r), which stays finite where
    the printed form would form f4 = 1 + γ1 G/D1² ~ 1e40.

    Args:
        x: state (12,) (uses angles and velocities).
        acc: (v̇, ẇ, u̇, q̇, ṗ, ṙ), shape (6,).
        params: :class:`~lbcs_jax.Params`.
        rel_tol: a thrust input is undefined where its direction factor is ≤ rel_tol.

    Returns:
        ``(U, defined)``: U (6,) with NaN where undefined, and the boolean mask (6,).
    """
    ph = params.physical
    k = ph.kappa
    vel = x[6:12]
    dirs = thrust_directions(x[3:6])
    force = ph.m * (acc[0:3] + jnp.stack([0.0, 0.0, ph.g])) + k[0:3] * vel[0:3]
    ok_t = jnp.abs(dirs) > rel_tol
    U_t = jnp.where(ok_t, force / jnp.where(ok_t, dirs, 1.0), jnp.nan)
    U_r = jnp.stack(
        [
            (ph.Ix * acc[3] + ph.l * k[3] * vel[3]) / ph.l,
            (ph.Iy * acc[4] + ph.l * k[4] * vel[4]) / ph.l,
            ph.Iz * acc[5] + k[5] * vel[5],
        ]
    )
    U = jnp.concatenate([U_t, U_r])
    ok = jnp.concatenate([ok_t, jnp.ones(3, bool)]) & jnp.isfinite(U)
    return jnp.where(ok, U, jnp.nan), ok
