"""The rotor map of eq. (4) and rotor limits, as pure JAX.

Eq. (4) links the virtual inputs to the squared rotor speeds Ω_i² (rad²/s²):

    U1 = K_F (Ω1² + Ω2² + Ω3² + Ω4²),  U2 = K_F (Ω3² − Ω1²),
    U3 = K_F (Ω2² − Ω4²),              U4 = K_M (Ω1² − Ω2² + Ω3² − Ω4²),

with U1 = |(U1x, U1y, U1z)|. :func:`deliver` takes the commanded six-vector of eq. (30) through it:
U1 from the norm, Ω² by inverting eq. (4), each Ω_i² clipped to [0, Ω_max²], and back to the
delivered six-vector with the direction of (U1x, U1y, U1z) kept. With Ω_max² from a thrust-to-weight
ratio (:func:`omega_max_squared`) K_F cancels from the delivered inputs: only K_M/K_F (m) matters
(docs/paper-notes.md, "The implemented loop").
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


def mixer(k_F, k_M) -> jax.Array:
    """The matrix A of eq. (4), (U1, U2, U3, U4) = A · (Ω1², Ω2², Ω3², Ω4²), shape (4, 4).

    Args:
        k_F: force constant K_F (N s²), scalar.
        k_M: torque constant K_M (N m s²), scalar.
    """
    z = jnp.zeros_like(jnp.asarray(k_F, jnp.float64))
    kf = z + k_F
    km = z + k_M
    return jnp.stack(
        [
            jnp.stack([kf, kf, kf, kf]),
            jnp.stack([-kf, z, kf, z]),
            jnp.stack([z, kf, z, -kf]),
            jnp.stack([km, -km, km, -km]),
        ]
    )


def inputs_from_omega2(w2: jax.Array, k_F, k_M) -> jax.Array:
    """(U1, U2, U3, U4) from Ω1²..Ω4² by eq. (4), shape (4,) (N, N, N, N m).

    Args:
        w2: squared rotor speeds (4,), rad²/s².
        k_F, k_M: eq. (4)'s constants (N s², N m s²), scalars.
    """
    return jnp.stack(
        [
            k_F * (w2[0] + w2[1] + w2[2] + w2[3]),
            k_F * (w2[2] - w2[0]),
            k_F * (w2[1] - w2[3]),
            k_M * (w2[0] - w2[1] + w2[2] - w2[3]),
        ]
    )


def omega2_from_inputs(U4: jax.Array, k_F, k_M) -> jax.Array:
    """Ω1²..Ω4² from (U1, U2, U3, U4) by inverting eq. (4) in closed form, shape (4,) (rad²/s²).

    Negative entries mean that no real rotor speeds give these inputs.

    Args:
        U4: (U1, U2, U3, U4), shape (4,) (N, N, N, N m).
        k_F, k_M: eq. (4)'s constants (N s², N m s²), scalars.
    """
    s, a, b, c = U4[0] / k_F, U4[1] / k_F, U4[2] / k_F, U4[3] / k_M
    odd, even = (s + c) / 2, (s - c) / 2  # Ω1² + Ω3², Ω2² + Ω4²
    return jnp.stack([(odd - a) / 2, (even + b) / 2, (odd + a) / 2, (even - b) / 2])


def omega_max_squared(thrust_to_weight, m, g, k_F) -> jax.Array:
    """Ω_max² (rad²/s²) such that four rotors at full speed lift ``thrust_to_weight`` times the weight.

    4 K_F Ω_max² = thrust_to_weight · m · g.

    Args:
        thrust_to_weight: the vehicle's thrust-to-weight ratio (> 0), scalar.
        m: the vehicle's (plant's) mass, kg; g: m/s²; k_F: N s².
    """
    return thrust_to_weight * m * g / (4.0 * k_F)


class Delivered(NamedTuple):
    """What the rotors deliver for one command (:func:`deliver`).

    Attributes:
        U: delivered virtual inputs (U1x, U1y, U1z, U2, U3, U4), shape (6,).
        omega2: delivered squared rotor speeds Ω1²..Ω4², shape (4,), rad²/s², in [0, Ω_max²].
        clipped: which rotors were clipped (commanded Ω_i² < 0 or > Ω_max²), bool (4,).
    """

    U: jax.Array
    omega2: jax.Array
    clipped: jax.Array


def _clip_omega2(w2: jax.Array, omega_max2) -> jax.Array:
    """Each Ω_i² clipped to [0, Ω_max²], shape (4,)."""
    return jnp.clip(w2, 0.0, omega_max2)


def deliver(U: jax.Array, k_F, k_M, omega_max2) -> Delivered:
    """The commanded six-vector of eq. (30) through eq. (4) and the rotor limits.

    U1 = |(U1x, U1y, U1z)|; Ω² from eq. (4) (:func:`omega2_from_inputs`); each Ω_i² clipped to
    [0, Ω_max²]; the delivered (U1, U2, U3, U4) from eq. (4) (:func:`inputs_from_omega2`); the delivered
    thrust vector is the delivered U1 along the commanded direction of (U1x, U1y, U1z) (zero where the
    command is zero).

    Args:
        U: commanded (U1x, U1y, U1z, U2, U3, U4), shape (6,), finite.
        k_F, k_M: eq. (4)'s constants (N s², N m s²), scalars.
        omega_max2: Ω_max² (rad²/s²), scalar (``inf``: only the lower clip at 0).

    Returns:
        :class:`Delivered`.
    """
    thrust = U[0:3]
    U1 = jnp.sqrt(jnp.sum(thrust * thrust))
    w2_cmd = omega2_from_inputs(jnp.concatenate([U1[None], U[3:6]]), k_F, k_M)
    w2 = _clip_omega2(w2_cmd, omega_max2)
    U4 = inputs_from_omega2(w2, k_F, k_M)
    positive = U1 > 0
    direction = thrust / jnp.where(positive, U1, 1.0)
    U_out = jnp.concatenate([jnp.where(positive, U4[0], 0.0) * direction, U4[1:4]])
    return Delivered(U=U_out, omega2=w2, clipped=w2 != w2_cmd)
