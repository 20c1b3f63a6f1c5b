"""How far is the paper's decoupled-thrust model from a real quadrotor?

The paper replaces the single collective thrust U1 by three independent inputs U1x, U1y,
U1z (eq. 6). A real vehicle has one thrust U1 ≥ 0 along its body z-axis b3 = R_r e3:

    p̈ = (U1/m)·b3 − g·e3 − κ·ṗ/m.

This module gives (i) metrics of how far the paper's commanded inputs are from a single
thrust, rotor speeds from eq. (4), and (ii) a *physical* closed loop: the paper's attitude
controller (U2, U3, U4) unchanged, and U1 = the projection of the paper's commanded force
on b3, clipped to [0, thrust_max]. It is selected with ``Settings(formulation="physical")``
and runs in ``simulate``/``sweep`` like the paper's model, in the barrier coordinates of
:mod:`lbcs_jax.formulation` (a physical crossing of a velocity bound shows there as η
diverging, and is labelled).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .controller import commanded_accelerations
from .model import thrust_directions
from .params import Params


def commanded_force(x: jax.Array, acc: jax.Array, params: Params) -> jax.Array:
    """The force (N, earth frame) the paper's controller asks for: m(acc + g e3) + κ·vel, (3,).

    Its components are U1x·(cφ sθ cψ + sφ sψ), U1y·(…), U1z·cφ cθ of eq. (6): finite even
    where U1x, U1y themselves are undefined (zero tilt).
    """
    ph = params.physical
    return ph.m * (acc[0:3] + jnp.stack([0.0, 0.0, ph.g])) + ph.kappa[0:3] * x[6:9]


def physical_plant(x: jax.Array, thrust: jax.Array, torques: jax.Array, params: Params) -> jax.Array:
    """ẋ of the single-thrust quadrotor: p̈ = (U1/m) b3 − g e3 − κ ṗ/m; attitude as eq. (6).

    Args:
        x: state (12,).
        thrust: collective thrust U1 (N), scalar.
        torques: (U2, U3, U4) as in eq. (6).
        params: :class:`~lbcs_jax.Params`.
    """
    ph = params.physical
    k = ph.kappa
    b3 = thrust_directions(x[3:6])
    trans = thrust * b3 / ph.m - k[0:3] * x[6:9] / ph.m - jnp.stack([0.0, 0.0, ph.g])
    rates = x[9:12]
    rot = jnp.stack(
        [
            ph.l / ph.Ix * torques[0] - ph.l * k[3] * rates[0] / ph.Ix,
            ph.l / ph.Iy * torques[1] - ph.l * k[4] * rates[1] / ph.Iy,
            torques[2] / ph.Iz - k[5] * rates[2] / ph.Iz,
        ]
    )
    return jnp.concatenate([x[6:9], rates, trans, rot])


def _clipped_thrust(x: jax.Array, acc_cmd: jax.Array, params: Params) -> jax.Array:
    """(commanded force · b3) clipped to [0, thrust_max] (N): the one thrust of the physical model."""
    f = commanded_force(x, acc_cmd, params)
    return jnp.clip(jnp.dot(f, thrust_directions(x[3:6])), 0.0, params.physical.thrust_max)


def physical_accelerations_from(x: jax.Array, acc_cmd: jax.Array, params: Params) -> jax.Array:
    """Physical-model accelerations (6,) given the paper's commanded ones ``acc_cmd`` (6,) at ``x``.

    U1 = (commanded force · b3) clipped to [0, thrust_max]; the attitude loop is the paper's.
    """
    ph = params.physical
    b3 = thrust_directions(x[3:6])
    u1 = _clipped_thrust(x, acc_cmd, params)
    trans = u1 * b3 / ph.m - ph.kappa[0:3] * x[6:9] / ph.m - jnp.stack([0.0, 0.0, ph.g])
    return jnp.concatenate([trans, acc_cmd[3:6]])


def physical_thrust(x: jax.Array, params: Params) -> jax.Array:
    """U1 of the physical closed loop: commanded force · b3, clipped to [0, thrust_max] (N)."""
    return _clipped_thrust(x, commanded_accelerations(x, params), params)


def physical_closed_loop(x: jax.Array, params: Params) -> jax.Array:
    """ẋ (12,) of the physical closed loop in natural coordinates (readable reference)."""
    return jnp.concatenate([x[6:12], physical_accelerations_from(x, commanded_accelerations(x, params), params)])


def rotor_speeds_squared(U: jax.Array, params: Params) -> jax.Array:
    """Ω1²..Ω4² from (U1, U2, U3, U4) by inverting eq. (4), shape (4,) (rad²/s²).

    U1 = K_F ΣΩ², U2 = K_F(Ω3² − Ω1²), U3 = K_F(Ω2² − Ω4²), U4 = K_M(Ω1² − Ω2² + Ω3² − Ω4²).
    Negative entries mean no real rotor speeds give these inputs.
    """
    ph = params.physical
    s, a, b, c = U[0] / ph.k_F, U[1] / ph.k_F, U[2] / ph.k_F, U[3] / ph.k_M
    odd, even = (s + c) / 2, (s - c) / 2  # Ω1² + Ω3², Ω2² + Ω4²
    return jnp.stack([(odd - a) / 2, (even + b) / 2, (odd + a) / 2, (even - b) / 2])


def inputs_from_rotor_speeds_squared(w2: jax.Array, params: Params) -> jax.Array:
    """(U1, U2, U3, U4) from Ω1²..Ω4² by eq. (4), shape (4,)."""
    ph = params.physical
    return jnp.stack(
        [
            ph.k_F * jnp.sum(w2),
            ph.k_F * (w2[2] - w2[0]),
            ph.k_F * (w2[1] - w2[3]),
            ph.k_M * (w2[0] - w2[1] + w2[2] - w2[3]),
        ]
    )


class Realizability(NamedTuple):
    """Per-state metrics (each of the shape of the batch).

    Attributes:
        U1_paper: √(U1x² + U1y² + U1z²) of eq. (4) (N); NaN where U1x or U1y is undefined.
        spread: (max − min)/max of |U1x|, |U1y|, |U1z| (0: a single thrust would do); NaN if undefined.
        force: magnitude of the commanded force m(acc + g e3) + κ vel (N): what one thrust must give.
        required_tilt: angle between that force and the vertical (rad): the tilt one thrust needs.
        tilt: actual tilt of the body z-axis from the vertical (rad).
        lateral_delivered: the part of the commanded horizontal force that one thrust along
            the actual b3 (the projection, clipped to [0, thrust_max]) delivers, as a fraction
            (1: all of it); NaN where the horizontal force is below 1 % of the weight.
        omega2: Ω1²..Ω4² from eq. (4) with U1 = the commanded force magnitude, (4,).
        negative_omega2: some Ω² < 0 (no real rotor speeds), bool.
        over_thrust: commanded force > thrust_max, bool.
    """

    U1_paper: jax.Array
    spread: jax.Array
    force: jax.Array
    required_tilt: jax.Array
    tilt: jax.Array
    lateral_delivered: jax.Array
    omega2: jax.Array
    negative_omega2: jax.Array
    over_thrust: jax.Array


def realizability(x: jax.Array, acc: jax.Array, U: jax.Array, params: Params) -> Realizability:
    """Realizability metrics at one state.

    Args:
        x: state (12,).
        acc: the closed-loop accelerations at x (6,), e.g. from a formulation.
        U: the paper's virtual inputs (6,) (NaN where undefined), e.g. from
            :func:`~lbcs_jax.model.inputs_for_accelerations`.
        params: :class:`~lbcs_jax.Params`.
    """
    f = commanded_force(x, acc, params)
    fn = jnp.linalg.norm(f)
    b3 = thrust_directions(x[3:6])
    a = jnp.abs(U[0:3])
    w2 = rotor_speeds_squared(jnp.stack([fn, U[3], U[4], U[5]]), params)
    ph = params.physical
    u1 = _clipped_thrust(x, acc, params)
    fh2 = jnp.sum(f[0:2] ** 2)
    big = fh2 > (0.01 * ph.m * ph.g) ** 2
    lateral = jnp.where(big, u1 * jnp.dot(b3[0:2], f[0:2]) / jnp.where(big, fh2, 1.0), jnp.nan)
    return Realizability(
        U1_paper=jnp.sqrt(jnp.sum(U[0:3] ** 2)),
        spread=(jnp.max(a) - jnp.min(a)) / jnp.max(a),
        force=fn,
        required_tilt=jnp.arctan2(jnp.linalg.norm(f[0:2]), f[2]),
        tilt=jnp.arccos(jnp.clip(b3[2], -1.0, 1.0)),
        lateral_delivered=lateral,
        omega2=w2,
        negative_omega2=jnp.any(w2 < 0),
        over_thrust=fn > params.physical.thrust_max,
    )


def summarize_realizability(xs, acc, U, params: Params) -> dict:
    """Summary numbers of :func:`realizability` over a trajectory (numpy in, dict out).

    Args:
        xs: states (n, 12); acc: closed-loop accelerations (n, 6); U: virtual inputs (n, 6).
        params: unbatched :class:`~lbcs_jax.Params`.
    """
    r = jax.vmap(realizability, (0, 0, 0, None))(jnp.asarray(xs), jnp.asarray(acc), jnp.asarray(U), params)
    r = jax.tree_util.tree_map(np.asarray, r)
    lat = r.lateral_delivered[np.isfinite(r.lateral_delivered)]
    return {
        "n_states": int(len(xs)),
        "fraction_over_thrust": float(np.mean(r.over_thrust)),
        "fraction_negative_omega2": float(np.mean(r.negative_omega2)),
        "max_force_N": float(np.max(r.force)),
        "median_force_N": float(np.median(r.force)),
        "thrust_max_N": float(params.physical.thrust_max),
        "median_required_tilt_rad": float(np.median(r.required_tilt)),
        "max_actual_tilt_rad": float(np.max(r.tilt)),
        "n_states_with_lateral_command": int(lat.size),
        "median_lateral_delivered": float(np.median(lat)) if lat.size else None,
        "median_spread": float(np.nanmedian(r.spread)) if np.isfinite(r.spread).any() else None,
        "fraction_U1_undefined": float(np.mean(~np.isfinite(r.U1_paper))),
    }
