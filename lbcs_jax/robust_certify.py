"""What L still proves when the closed loop is disturbed: bounded forces, constant wind, sampling.

The certificates of :mod:`lbcs_jax.certify` rest on eq. (29), L̇ = −Σ δ_i vel_i², which holds only
for the ideal loop (31). Here the commanded accelerations of eqs. (23)–(28) are perturbed by
``d`` (6,) — a force per unit mass on (v̇, ẇ, u̇) such as wind/m, a torque per inertia on (q̇, ṗ, ṙ), or
the input error of a zero-order hold — and the time derivative of L along the perturbed field is

    L̇ = −Σ δ_i vel_i² + Σ (∂L/∂vel_i)·d_i,     ∂L/∂vel = (f4 v, f5 w, f6 u, g4 q, g5 p, g6 r)

(section IV-B's partials). From it (derivations, tightness and limits: docs/certificates.md,
"Under disturbances and implementation errors"):

- an instantaneous bound under |d_i| ≤ D_i (:func:`lyapunov_rate_bound`), attained by the
  worst-case disturbance (:func:`worst_disturbance`);
- for a constant disturbance d, the function W = L − d·e (e = position − τ, d translational) with
  Ẇ = −Σ δ_i vel_i² + Σ (f_{i+3} − 1)·vel_i·d_i (:func:`shifted_lyapunov_rate`): on the set
  {W ≤ ε²B_min + w} the speeds obey ½Σ vel² ≤ w + |d|²/(2k), k = 1 + B_min, and Ẇ ≤ Q(w)
  (:func:`shifted_growth_bound`); hence a time over which the velocity constraint provably holds
  under a constant wind (:func:`wind_hold_time`) and the wind above which L proves nothing
  (:func:`critical_wind`);
- the closed loop's shifted equilibrium under a constant wind (:func:`steady_offset`);
- for the sampled loop, the hold error as an input error Λ·(1 + delay)·h·S
  (:func:`zoh_input_error_bound`) and the period below which the bound keeps L decreasing at a state
  (:func:`max_sampling_period`).

Units: d in m/s² (translational) and rad/s² (rotational); wind in N (the implemented loop adds
wind/m to the translational accelerations, :mod:`lbcs_jax.sampled`). All functions take unbatched
:class:`~lbcs_jax.Params` and are jit/vmap-able; upper bounds are rounded up and lower bounds down
by :data:`~lbcs_jax.certify.ROUNDING_SLACK`.
"""

import jax
import jax.numpy as jnp

from .certify import ROUNDING_SLACK, barrier_floor
from .controller import commanded_accelerations, lyapunov_partials
from .lyapunov import lyapunov

_UP, _DOWN = 1.0 + ROUNDING_SLACK, 1.0 - ROUNDING_SLACK


def velocity_gradient(x, params) -> jax.Array:
    """∂L/∂vel of eq. (20) from the paper's partials: (f4 v, f5 w, f6 u, g4 q, g5 p, g6 r), shape (6,).

    Args:
        x: state (12,) in D(L), eq. (5) order.
        params: :class:`~lbcs_jax.Params`.
    """
    pr = lyapunov_partials(x, params)
    return jnp.concatenate([pr.f[3:6], pr.g[3:6]]) * x[6:12]


def wind_acceleration(wind, params) -> jax.Array:
    """The perturbation (6,) that a constant earth-frame force ``wind`` (3,), N, adds to eq. (6):
    (wind/m, 0, 0, 0), m/s² (the implemented loop's model, :mod:`lbcs_jax.sampled`)."""
    w = jnp.asarray(wind, jnp.float64)
    return jnp.concatenate([w / params.physical.m, jnp.zeros(3)])


def perturbed_lyapunov_rate(x, params, d) -> jax.Array:
    """L̇ along the closed loop (31) with the accelerations perturbed by ``d``:
    −Σ δ_i vel_i² + Σ (∂L/∂vel_i)·d_i (eq. 29 plus the disturbance work).

    Args:
        x: state (12,) in D(L).
        params: :class:`~lbcs_jax.Params`.
        d: perturbation of (v̇, ẇ, u̇, q̇, ṗ, ṙ), shape (6,), m/s² and rad/s².
    """
    vel = x[6:12]
    return -jnp.sum(params.gains.delta * vel * vel) + jnp.sum(velocity_gradient(x, params) * d)


def disturbance_work_bound(x, params, D) -> jax.Array:
    """Σ |∂L/∂vel_i|·D_i: the largest disturbance work on L at ``x`` over |d_i| ≤ D_i.

    Args:
        x: state (12,) in D(L).
        params: :class:`~lbcs_jax.Params`.
        D: bounds on |d_i|, shape (6,) (or broadcastable), m/s² and rad/s², ≥ 0.
    """
    return jnp.sum(jnp.abs(velocity_gradient(x, params)) * D) * _UP


def lyapunov_rate_bound(x, params, D) -> jax.Array:
    """Upper bound on L̇ at ``x`` for every perturbation with |d_i| ≤ D_i:
    −Σ δ_i vel_i² + Σ |∂L/∂vel_i|·D_i, attained by :func:`worst_disturbance`.

    Args: as :func:`disturbance_work_bound`.
    """
    vel = x[6:12]
    dissipation = jnp.sum(params.gains.delta * vel * vel) * _DOWN
    return disturbance_work_bound(x, params, D) - dissipation


def worst_disturbance(x, params, D) -> jax.Array:
    """The perturbation within |d_i| ≤ D_i that maximises L̇ at ``x``: D_i·sign(∂L/∂vel_i), shape (6,)."""
    return jnp.sign(velocity_gradient(x, params)) * jnp.broadcast_to(D, (6,))


def shifted_lyapunov(x, params, d) -> jax.Array:
    """W = L − d_{1:3}·e of a constant perturbation ``d`` (6,): the energy of the wind's potential
    subtracted (e = position − τ). Only the translational part of ``d`` enters."""
    e = x[0:3] - params.target.tau
    return lyapunov(x, params) - jnp.sum(d[0:3] * e)


def shifted_lyapunov_rate(x, params, d) -> jax.Array:
    """Ẇ along the perturbed closed loop for a constant ``d`` (6,) with zero rotational part:
    −Σ δ_i vel_i² + Σ_{i≤3} (f_{i+3} − 1)·vel_i·d_i, with f_{i+3} − 1 = γ_i G/D_i² (section IV-B)."""
    pr = lyapunov_partials(x, params)
    vel = x[6:12]
    work = jnp.sum((pr.f[3:6] - 1.0) * vel[0:3] * d[0:3])
    return -jnp.sum(params.gains.delta * vel * vel) + work


def shifted_region(w, params, d):
    """Bounds that hold on R(w) = {x ∈ D(L): W(x) ≤ ε²B_min + w} for a constant ``d`` (6,).

    From L ≥ k·V1 + V3 + ε²B_min (k = 1 + B_min; V2 ≥ 0, G·B ≥ (V1 + ε²)·B_min) and
    W ≥ L − |d||e|: (k/2)|e|² + V3 ≤ w + |d||e|.

    Returns:
        (speed2, e_max, G_max): the bound w + |d|²/(2k) on ½Σ vel², (m/s)²; the bound
        (|d| + sqrt(|d|² + 2kw))/k on |e|, m; and ε² + e_max²/2 on G, m².
    """
    b = barrier_floor(params)
    k = 1.0 + b
    dn = jnp.sqrt(jnp.sum(d[0:3] ** 2))
    w = jnp.maximum(w, 0.0)
    speed2 = (w + dn**2 / (2.0 * k)) * _UP
    e_max = (dn + jnp.sqrt(dn**2 + 2.0 * k * w)) / k * _UP
    G_max = (params.gains.eps**2 + 0.5 * e_max**2) * _UP
    return speed2, e_max, G_max


def shifted_growth_bound(w, params, d) -> jax.Array:
    """Q(w) ≥ Ẇ on R(w) (see :func:`shifted_region`), for a constant ``d`` (6,), zero rotational part.

    On R(w), vel_i² ≤ 2·speed2 gives D_i ≥ ½vmax_i² − speed2 =: D̲_i, so γ_i G/D_i² ≤ η_i := γ_i G_max/D̲_i²;
    |vel_i|(η_i|d_i| − δ_i|vel_i|) ≤ η_i² d_i²/(4δ_i) (completing the square). Q = Σ_{i≤3} η_i² d_i²/(4δ_i);
    ``inf`` where D̲_i ≤ 0 for a channel with d_i ≠ 0 (R(w) may then touch that bound: no claim).
    """
    speed2, _, G_max = shifted_region(w, params, d)
    gn, vmax = params.gains, params.limits.vel_max[0:3]
    floor = (0.5 * vmax**2) * _DOWN - speed2
    dt = jnp.abs(d[0:3])
    eta = gn.gamma[0:3] * G_max / jnp.where(floor > 0, floor, 1.0) ** 2
    q = jnp.where(dt > 0, jnp.where(floor > 0, eta**2 * dt**2 / (4.0 * gn.delta[0:3]), jnp.inf), 0.0)
    return jnp.sum(q) * _UP


def critical_wind(x0, params, direction) -> jax.Array:
    """The wind magnitude (N) along ``direction`` (3,) above which the W-certificate proves nothing
    from ``x0``; below it :func:`wind_hold_time` is > 0.

    With d = s·n/m (n the unit direction) the certificate needs some w with
    W(x0) − ε²B_min ≤ w and w + s²/(2k) < ½vmax_i² for every translational channel n_i ≠ 0
    (k = 1 + B_min): s²/(2k) − s·(n·e0) + (L(x0) − ε²B_min − ½vmax_i²) < 0, whose positive root is

        s* = k·(n·e0) + sqrt(k²(n·e0)² + 2k·(½vmax_i² − L(x0) + ε²B_min)),

    the smallest over the channels n moves; at rest on the target, s* = vmax_i·sqrt(k) (m/s²).

    Args:
        x0: initial state (12,) in D(L).
        params: :class:`~lbcs_jax.Params`.
        direction: wind direction (3,), earth frame (normalised here).

    Returns:
        m·s*, N (0 where L(x0) already exceeds the level the speed bound allows).
    """
    b = barrier_floor(params)
    k = 1.0 + b
    n = jnp.asarray(direction, jnp.float64)
    n = n / jnp.sqrt(jnp.sum(n * n))
    e0 = x0[0:3] - params.target.tau
    ne = jnp.sum(n * e0)
    w0 = lyapunov(x0, params) * _UP - params.gains.eps**2 * b
    vmax = params.limits.vel_max[0:3]
    disc = (k * ne) ** 2 + 2.0 * k * (0.5 * vmax**2 * _DOWN - w0)
    root = jnp.where(disc > 0, k * ne + jnp.sqrt(jnp.maximum(disc, 0.0)), 0.0)
    root = jnp.where(jnp.abs(n) > 0, jnp.maximum(root, 0.0), jnp.inf)
    return params.physical.m * jnp.min(root) * _DOWN


def wind_hold_time(x0, params, wind, *, n_levels: int = 512) -> jax.Array:
    """A time (s) over which the velocity constraint provably holds under the constant ``wind``.

    Continuity argument (docs/certificates.md): with d = :func:`wind_acceleration` (wind), W(x0) =
    ε²B_min + w0 and a level w > w0, the trajectory stays in R(w) — where L is bounded, so it stays in
    D(L) (L → ∞ at its boundary), and every speed obeys vel_i² ≤ 2·speed2 < vmax_i² — at least until
    t = (w − w0)/Q(w) (:func:`shifted_growth_bound`). The largest of these over ``n_levels`` levels w
    in (w0, min_i ½vmax_i² − |d|²/(2k)) is returned; 0 when that interval is empty (wind at or above
    :func:`critical_wind`); ``inf`` for zero wind (eq. 29: W = L is non-increasing).

    Args:
        x0: initial state (12,) in D(L).
        params: :class:`~lbcs_jax.Params`.
        wind: constant earth-frame force (3,), N.
        n_levels: number of levels w tried (static).
    """
    d = wind_acceleration(wind, params)
    b = barrier_floor(params)
    floor = params.gains.eps**2 * b
    w0 = shifted_lyapunov(x0, params, d) * _UP - floor
    w0 = jnp.maximum(w0, 0.0)
    k = 1.0 + b
    dn2 = jnp.sum(d[0:3] ** 2)
    vmax = params.limits.vel_max[0:3]
    moved = jnp.abs(d[0:3]) > 0
    w_hi = jnp.min(jnp.where(moved, 0.5 * vmax**2 * _DOWN, jnp.inf)) - dn2 / (2.0 * k)
    frac = (jnp.arange(n_levels) + 1.0) / (n_levels + 1.0)
    levels = w0 + (w_hi - w0) * frac
    q = jax.vmap(lambda w: shifted_growth_bound(w, params, d))(levels)
    t = jnp.where(q > 0, (levels - w0) / jnp.where(q > 0, q, 1.0), jnp.inf) * _DOWN
    best = jnp.max(t)
    return jnp.where(dn2 == 0, jnp.inf, jnp.where(w_hi > w0, best, 0.0))


def steady_offset(params, wind, *, iterations: int = 30) -> jax.Array:
    """The closed loop's equilibrium under a constant ``wind`` (3,), N: the state x_w (12,) at rest.

    At rest the perturbed eqs. (23)–(28) vanish where f_k = d_k·f_{k+3} (k = 1, 2, 3) and g_k = 0, six
    equations in the position error and the angles, solved by Newton's method (``iterations``
    static steps, Jacobian by autodiff) from the linear estimate e = d/(3 + B_min) (at rest and level
    f_k = (3 + B)·e_k and f_{k+3} ≈ 1). Check the residual (:func:`lbcs_jax.controller.closed_loop`
    plus d) where it matters: Newton's method is not guaranteed to converge for large winds.

    Returns:
        x_w, shape (12,), zero velocities.
    """
    d = wind_acceleration(wind, params)
    tau = params.target.tau

    def state(p):
        return jnp.concatenate([tau + p[0:3], p[3:6], jnp.zeros(6)])

    def residual(p):
        return commanded_accelerations(state(p), params) + d

    p0 = jnp.concatenate([d[0:3] / (3.0 + barrier_floor(params)), jnp.zeros(3)])

    def step(_, p):
        J = jax.jacfwd(residual)(p)
        return p - jnp.linalg.solve(J, residual(p))

    return state(jax.lax.fori_loop(0, iterations, step, p0))


def zoh_input_error_bound(*, period, lipschitz, speed, delay_periods=0) -> jax.Array:
    """Bound on the zero-order hold's input error between samples: Λ·(1 + delay)·h·S.

    Between samples the plant receives the accelerations commanded at the sample x_k (with one period
    of delay, at x_{k−1}) instead of those at x(t); if the commanded accelerations are Λ-Lipschitz
    (per entry, in the ∞-norm) on a set containing the segment and |ẋ|_∞ ≤ S there, then
    |d_i(t)| ≤ Λ·|x(t) − x_k|_∞ ≤ Λ·S·(1 + delay)·h.

    Args:
        period: h = 1/f, s.
        lipschitz: Λ of the commanded accelerations, 1/s² (per unit of state).
        speed: S, bound on |ẋ|_∞ over the period (state units per second).
        delay_periods: 0 or 1.
    """
    return lipschitz * speed * (1.0 + delay_periods) * jnp.asarray(period) * _UP


def max_sampling_period(x, params, *, lipschitz, speed, delay_periods=0) -> jax.Array:
    """The period h (s) below which the bound of :func:`lyapunov_rate_bound` with the hold error of
    :func:`zoh_input_error_bound` (the same on all six channels) is negative at ``x``:

        h* = Σ δ_i vel_i² / (Λ·S·(1 + delay)·Σ |∂L/∂vel_i|).

    It tends to 0 with the speeds (h* ∝ |vel| as vel → 0) and is 0 at rest: the hold error is first
    order in h while the dissipation is second order in |vel|, so for a given h the bound proves a
    decrease only outside a slab |vel| ≳ Λ·S·(1 + delay)·h·f/δ about zero speed (f ≈ f_{k+3}).

    Args:
        x: state (12,) in D(L).
        params: :class:`~lbcs_jax.Params`.
        lipschitz, speed, delay_periods: as :func:`zoh_input_error_bound`.
    """
    vel = x[6:12]
    diss = jnp.sum(params.gains.delta * vel * vel) * _DOWN
    work = jnp.sum(jnp.abs(velocity_gradient(x, params))) * lipschitz * speed * (1.0 + delay_periods) * _UP
    ratio = jnp.where(work > 0, diss / jnp.where(work > 0, work, 1.0), jnp.inf) * _DOWN
    return jnp.where(diss > 0, ratio, 0.0)
