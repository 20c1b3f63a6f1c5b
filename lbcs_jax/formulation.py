"""Coordinates in which the closed loop (31) is integrated.

``natural``: the paper's state x (12,) as is; the readable reference.

``barrier``: internal state ``y = (e, φ, θ, ψ, η)`` with

* error coordinates ``e = (x, y, z) − τ`` — the closed loop depends on the position only
  through e, so the distance to the target keeps full relative precision near arrival;
* barrier coordinates for the six velocities, ``vel_k = vmax_k·tanh(η_k)``, so the bound
  |vel_k| < vmax_k cannot be crossed and the margin is computed without cancellation:
  ``D_k = ½ vmax_k² sech²η_k = 2 vmax_k² m/(1 + m)²`` with ``m = exp(−2|η_k|)``;
* ``η̇_k = vel̇_k·vmax_k/(2 D_k) = −(f_k + δ_k vel_k)·vmax_k·D_k / (2 (D_k² + γ_k G))``, the
  sign-corrected eq. (31) by the chain rule, written so that 1/D² is never formed (no
  overflow when D_k ~ 1e-24, no lost digits).

Why: along the paper's trajectories the velocities hug their bounds (1 − u/umax < 1e-12),
where ``vmax − v`` has no correct digits left (docs/paper-notes.md, "numerical traps").
The angles stay far from their bounds in the paper's scenarios and are kept as they are.

Each formulation is a :class:`Formulation` of pure functions (jit/vmap-able).
"""

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .controller import closed_loop, commanded_accelerations, partials_from_parts
from .elementary import tanh_from_exp
from .lyapunov import domain_margins, lyapunov, lyapunov_from_parts, target_error
from .params import Params
from .realizability import physical_accelerations_from


class Formulation(NamedTuple):
    """The functions a formulation provides (all pure, state shape (12,)).

    Attributes:
        to_internal: ``(x, params) -> y``.
        from_internal: ``(y, params) -> x``.
        vector_field: ``(y, params) -> ẏ`` — the closed loop (31) in these coordinates.
        lyapunov: ``(y, params) -> L`` — eq. (20) from the internal state.
        margins: ``(y, params) -> (S1..S3, D1..D6)`` (9,) from the internal state.
        position_error: ``(y, params) -> position − τ`` (3,), m, with the digits the
            internal state carries.
        accelerations: ``(y, params) -> (v̇, ẇ, u̇, q̇, ṗ, ṙ)`` (6,), the closed-loop
            accelerations of eqs. (23)–(28) (for the virtual inputs along a trajectory).
    """

    to_internal: Callable
    from_internal: Callable
    vector_field: Callable
    lyapunov: Callable
    margins: Callable
    position_error: Callable
    accelerations: Callable


def _identity(x, params):
    return x


def sech2(eta: jax.Array) -> jax.Array:
    """sech²η = 4m/(1 + m)², m = exp(−2|η|): full relative precision for every η."""
    return _sech2_from_exp(jnp.exp(-2.0 * jnp.abs(eta)))


def _sech2_from_exp(m):
    return 4.0 * m / (1.0 + m) ** 2


def _velocities(eta, vmax):
    """vel = vmax·tanh η and D = ½ vmax² sech²η (6,) from one exp(−2|η|) (elementary.py: why)."""
    m = jnp.exp(-2.0 * jnp.abs(eta))
    return vmax * tanh_from_exp(eta, m), 0.5 * vmax**2 * _sech2_from_exp(m)


def to_barrier(x: jax.Array, params: Params) -> jax.Array:
    """Natural state (12,) → barrier-formulation state ``(e, angles, η)`` (12,)."""
    e = x[0:3] - params.target.tau
    eta = jnp.arctanh(x[6:12] / params.limits.vel_max)
    return jnp.concatenate([e, x[3:6], eta])


def from_barrier(y: jax.Array, params: Params) -> jax.Array:
    """Barrier-formulation state (12,) → natural state (12,)."""
    vel, _ = _velocities(y[6:12], params.limits.vel_max)
    return jnp.concatenate([y[0:3] + params.target.tau, y[3:6], vel])


def _barrier_parts(y, params):
    vmax = params.limits.vel_max
    e, ang, eta = y[0:3], y[3:6], y[6:12]
    vel, D = _velocities(eta, vmax)
    amax = params.limits.angle_max
    S = 0.5 * (amax - ang) * (amax + ang)
    return e, ang, vel, S, D


def barrier_margins(y: jax.Array, params: Params) -> jax.Array:
    """(S1..S3, D1..D6) (9,) from the barrier state, D without cancellation."""
    _, _, _, S, D = _barrier_parts(y, params)
    return jnp.concatenate([S, D])


def barrier_lyapunov(y: jax.Array, params: Params) -> jax.Array:
    """L of eq. (20) from the barrier state (margins exact)."""
    return lyapunov_from_parts(*_barrier_parts(y, params), params)


def _barrier_num_den(y, params):
    gn = params.gains
    e, ang, vel, S, D = _barrier_parts(y, params)
    f123, g123, G = partials_from_parts(e, ang, S, D, params)
    num = jnp.concatenate([f123, g123]) + gn.delta * vel
    return vel, D, num, D * D + gn.gamma * G


def barrier_vector_field(y: jax.Array, params: Params) -> jax.Array:
    """ẏ of the sign-corrected eq. (31) in barrier coordinates, shape (12,)."""
    vel, D, num, den = _barrier_num_den(y, params)
    eta_dot = -num * params.limits.vel_max * D / (2.0 * den)
    return jnp.concatenate([vel, eta_dot])


def barrier_accelerations(y: jax.Array, params: Params) -> jax.Array:
    """Closed-loop (v̇, ẇ, u̇, q̇, ṗ, ṙ) from the barrier state: −num·D²/(D² + γG), shape (6,)."""
    vel, D, num, den = _barrier_num_den(y, params)
    return -num * (D * D) / den


def _physical_barrier_accelerations(y, params):
    return physical_accelerations_from(from_barrier(y, params), barrier_accelerations(y, params), params)


def _physical_barrier_vector_field(y, params):
    vmax = params.limits.vel_max
    _, _, vel, _, D = _barrier_parts(y, params)
    acc = _physical_barrier_accelerations(y, params)
    return jnp.concatenate([vel, acc * vmax / (2.0 * D)])  # η̇ = vel̇·vmax/(2D)


def _physical():
    return Formulation(
        to_internal=to_barrier,
        from_internal=from_barrier,
        vector_field=_physical_barrier_vector_field,
        lyapunov=barrier_lyapunov,
        margins=barrier_margins,
        position_error=lambda y, params: y[0:3],
        accelerations=_physical_barrier_accelerations,
    )


FORMULATIONS = {
    "natural": Formulation(
        to_internal=_identity,
        from_internal=_identity,
        vector_field=closed_loop,
        lyapunov=lyapunov,
        margins=domain_margins,
        position_error=target_error,
        accelerations=commanded_accelerations,
    ),
    "barrier": Formulation(
        to_internal=to_barrier,
        from_internal=from_barrier,
        vector_field=barrier_vector_field,
        lyapunov=barrier_lyapunov,
        margins=barrier_margins,
        position_error=lambda y, params: y[0:3],
        accelerations=barrier_accelerations,
    ),
}
FORMULATIONS["physical"] = _physical()
"""Names accepted by ``simulate(formulation=...)``: ``barrier`` and ``natural`` integrate the
paper's model (31); ``physical`` integrates the single-thrust model of
:mod:`lbcs_jax.realizability` in the barrier coordinates."""
