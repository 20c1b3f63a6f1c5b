"""What the Lyapunov-like function proves without integrating: bands, traps and time bounds.

Everything here follows from three facts about the closed loop (31), none of which needs a
numerical solution:

1. eq. (29): L̇ = −Σ δ_i vel_i² ≤ 0, so L(t) ≤ L(t0) for t ≥ t0;
2. D(L) is forward invariant and bounds every velocity, |vel_i| < vmax_i (section III-B.2), so
   L̇ > −R with R = Σ δ_i vmax_i² (:func:`dissipation_rate_bound`), and L(t) ≥ L(t0) − R·(t − t0);
3. the structure of L, eq. (20): L = V + G·B with B = Σ ξ_s/S_s + Σ γ_d/D_d ≥ B_min
   (:func:`barrier_floor`) and G = V1 + ε² (eq. 21).

From them: a **band** for L(t) (:func:`lyapunov_band`); a **trap**: once L ≤ c, the distance to the
target never exceeds :func:`trap_radius` (c) again, and the margins never fall below
:func:`margin_floors` (c) (the paper's eqs. 34–35, sharpened); an **earliest settle time**: the
settled set (:func:`settled_level`) has L ≤ L_Σ, so no trajectory can be in it before
(L(t0) − L_Σ)/R; a **rest level** (:func:`rest_level`): once L ≤ c_Σ the trajectory is settled for
good; and an **earliest reach time** from the velocity bounds alone
(:func:`reach_time_bound`). Derivations: docs/certificates.md.

Rounding: every bound is evaluated in float64 with a few dozen operations; upper bounds are
multiplied by ``1 + 1e-12`` and lower bounds by ``1 − 1e-12`` (:data:`ROUNDING_SLACK`), more than
a hundred times the accumulated rounding of that many operations, so a printed bound is not
invalidated by the arithmetic that produced it. The pure functions take unbatched
:class:`~lbcs_jax.Params` and are jit/vmap-able; :func:`certify` validates and wraps them.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .controller import closed_loop
from .lyapunov import lyapunov
from .params import Params, require_one_set, validate_params, validate_state
from .store import jsonable

ROUNDING_SLACK = 1e-12
"""Relative outward rounding applied to every certified bound (see the module docstring)."""
_UP, _DOWN = 1.0 + ROUNDING_SLACK, 1.0 - ROUNDING_SLACK

DEFAULT_TOLERANCES = {"speed_tol": 0.05, "rate_tol": 0.05, "angle_tol_frac": 0.5}
"""The settled set's tolerances, the same as :class:`~lbcs_jax.Settings`' ``converged`` label:
max(|v|, |w|, |u|) ≤ 0.05 m/s, max(|q|, |p|, |r|) ≤ 0.05 rad/s and |angle_i| ≤ 0.5·angle_max_i;
the radius is the target's r_τ."""


def barrier_floor(params: Params) -> jax.Array:
    """B_min = Σ 2ξ_s/amax_s² + Σ 2γ_d/vmax_d²: the smallest value of the bracket of eq. (20)
    on D(L) (each S_s ≤ ½amax_s², D_d ≤ ½vmax_d², with equality at zero angle/velocity)."""
    gn, lim = params.gains, params.limits
    return (jnp.sum(2.0 * gn.xi / lim.angle_max**2) + jnp.sum(2.0 * gn.gamma / lim.vel_max**2)) * _DOWN


def lyapunov_floor(params: Params) -> jax.Array:
    """inf of L over D(L) = ε²·B_min, attained at the equilibrium x_e (target, level, at rest)."""
    return params.gains.eps**2 * barrier_floor(params) * _DOWN


def dissipation_rate_bound(params: Params) -> jax.Array:
    """R = Σ δ_i vmax_i²: on D(L), −L̇ = Σ δ_i vel_i² < R (eq. 29 with |vel_i| < vmax_i), 1/s × L units."""
    return jnp.sum(params.gains.delta * params.limits.vel_max**2) * _UP


def lyapunov_band(L0, t, params: Params):
    """Bounds on L(t0 + t) for a trajectory with L(t0) = L0, for t ≥ 0 (s).

    Returns:
        (lower, upper): ``max(L_inf, L0 − R·t)`` and ``L0`` (broadcast over ``t``).
    """
    t = jnp.asarray(t)
    low = jnp.maximum(lyapunov_floor(params), L0 * _DOWN - dissipation_rate_bound(params) * t)
    return low, jnp.broadcast_to(L0, low.shape)


def trap_level(radius, params: Params) -> jax.Array:
    """The L below which the distance to the target stays ≤ ``radius`` (m) for all later time:
    ε²·B_min + (1 + B_min)·radius²/2, since L ≥ V1 + G·B_min = (1 + B_min)·V1 + ε²·B_min."""
    b = barrier_floor(params)
    return (params.gains.eps**2 * b + (1.0 + b) * 0.5 * jnp.asarray(radius) ** 2) * _DOWN


def trap_radius(c, params: Params) -> jax.Array:
    """Largest distance to the target (m) on {L ≤ c}: sqrt(2·(c − ε²B_min)/(1 + B_min)).

    Once a trajectory has L ≤ c it never leaves the ball of this radius (L is non-increasing).
    """
    b = barrier_floor(params)
    return jnp.sqrt(2.0 * jnp.maximum(c * _UP - params.gains.eps**2 * b, 0.0) / (1.0 + b)) * _UP


def margin_floors(c, params: Params):
    """Smallest margins S_s, D_d on {L ≤ c} (the paper's eqs. 34–35, sharpened).

    L ≥ G·B ≥ G·(ξ_s/S_s + B_min − 2ξ_s/amax_s²) and G ≥ ε² give
    S_s ≥ ξ_s / (c/ε² − B_min + 2ξ_s/amax_s²); likewise for D_d with γ_d, vmax_d.

    Returns:
        (S_floor (3,), D_floor (6,)), rad² and (m/s)² or (rad/s)².
    """
    gn, lim = params.gains, params.limits
    b = barrier_floor(params) * _DOWN / _UP  # a smaller B_min only loosens the floors
    top = c * _UP / gn.eps**2 - b
    S = gn.xi / (top + 2.0 * gn.xi / lim.angle_max**2) * _DOWN
    D = gn.gamma / (top + 2.0 * gn.gamma / lim.vel_max**2) * _DOWN
    return S, D


def settled_level(params: Params, *, radius=None, speed_tol=0.05, rate_tol=0.05, angle_tol_frac=0.5) -> jax.Array:
    """A rigorous upper bound L_Σ of L over the settled set Σ (inf if Σ is not inside D(L)).

    Σ = {|e| ≤ radius, max(|v|,|w|,|u|) ≤ speed_tol, max(|q|,|p|,|r|) ≤ rate_tol,
    |angle_i| ≤ angle_tol_frac·amax_i}. Each term of L is bounded by monotonicity: V1 ≤ r²/2;
    V3 ≤ ½(3 s² + 3 ω²); G ≤ r²/2 + ε²; S_s, D_d are smallest at the largest |angle|, |vel|; and each
    arm vector of V2 is e + l·(R e_k − e_k) with |R e_k − e_k| ≤ the sum of the two Euler angles
    that move e_k (|R_a(α) v − v| ≤ |α| for a unit v), so V2 ≤ ½Σ_k (r + l·α_k)².

    Args:
        params: :class:`~lbcs_jax.Params` (unbatched).
        radius: target radius r (m); default the target's r_τ.
        speed_tol, rate_tol: m/s, rad/s. angle_tol_frac: fraction of each angle bound, in [0, 1).
    """
    lim, gn, l = params.limits, params.gains, params.physical.l
    r = params.target.radius if radius is None else jnp.asarray(radius)
    alpha = angle_tol_frac * lim.angle_max
    vel = jnp.concatenate([jnp.full(3, speed_tol), jnp.full(3, rate_tol)])
    ok = (angle_tol_frac < 1.0) & jnp.all(vel < lim.vel_max)
    vel = jnp.minimum(vel, lim.vel_max)
    S = 0.5 * (lim.angle_max - alpha) * (lim.angle_max + alpha)
    D = 0.5 * (lim.vel_max - vel) * (lim.vel_max + vel)
    B = jnp.sum(gn.xi / S) + jnp.sum(gn.gamma / D)
    V1 = 0.5 * r**2
    # e1 is moved by θ and ψ, e2 by φ and ψ (R = Rz(ψ)Ry(θ)Rx(φ)); |R e_k − e_k| ≤ 2 always.
    arm1 = r + l * jnp.minimum(alpha[1] + alpha[2], 2.0)
    arm2 = r + l * jnp.minimum(alpha[0] + alpha[2], 2.0)
    V2 = 0.5 * (arm1**2 + arm2**2)
    V3 = 0.5 * jnp.sum(vel**2)
    level = (V1 + V2 + V3 + (V1 + gn.eps**2) * B) * _UP
    return jnp.where(ok & jnp.all(S > 0) & jnp.all(D > 0), level, jnp.inf)


def rest_level(params: Params, *, radius=None, speed_tol=0.05, rate_tol=0.05, angle_tol_frac=0.5) -> jax.Array:
    """A rigorous level c_Σ with {L ≤ c_Σ} ⊂ Σ, the settled set of :func:`settled_level`: once a
    trajectory has L ≤ c_Σ it is settled at that time and at every later time (L is non-increasing).

    A lower bound of L on the complement of Σ, from L ≥ k·V1 + V2 + V3 + ε²B_min with k = 1 + B_min
    (G·B ≥ (V1 + ε²)·B_min): |e| > r gives L > k·r²/2 + ε²B_min; a speed above s, ½s² + ε²B_min; a rate
    above ω, ½ω² + ε²B_min; an angle past α_i = angle_tol_frac·amax_i, the smallest of
    ½k·e_j² + ½(e_j + a)² + ½(e_j + b)² over the error e_j that two arms of V2 share,
    ½(a² + b² − (a + b)²/(k + 2)) ≥ κ·(a² + b²) with κ = k/(2(k + 2)): the z arms give
    κ·l²(sin²θ + sin²φ·cos²θ) ≥ κ·l²·max(sin²θ, sin²φ), the y arms ≥ κ·l²cos²θ·sin²ψ with
    cos²θ ≥ cos²θmax on D(L) (docs/certificates.md).

    Args: as :func:`settled_level`.
    """
    tols = dict(speed_tol=speed_tol, rate_tol=rate_tol, angle_tol_frac=angle_tol_frac)
    return jnp.min(rest_pieces(params, radius=radius, **tols)) * _DOWN


def rest_pieces(params: Params, *, radius=None, speed_tol=0.05, rate_tol=0.05, angle_tol_frac=0.5) -> jax.Array:
    """The lower bounds of L on the ten pieces of the complement of the settled set that
    :func:`rest_level` takes the smallest of (unrounded), shape (10,): |e| > r; |v|, |w|, |u| > speed_tol;
    |q|, |p|, |r| > rate_tol; |φ|, |θ|, |ψ| > angle_tol_frac·amax. A tolerance below 0 or NaN counts as
    0: its piece is then all of D(L), bounded by the floor ε²B_min that L exceeds everywhere (jit-able,
    so no error is raised; :func:`certify` and ``Settings`` reject such values)."""
    lim, gn, l = params.limits, params.gains, params.physical.l
    r = params.target.radius if radius is None else jnp.asarray(radius)
    r, speed_tol, rate_tol, angle_tol_frac = (
        jnp.where(v > 0, v, 0.0) for v in map(jnp.asarray, (r, speed_tol, rate_tol, angle_tol_frac))
    )  # NaN > 0 is False
    b = barrier_floor(params)
    floor, k = gn.eps**2 * b, 1.0 + b
    a0 = angle_tol_frac * lim.angle_max
    c2 = jnp.cos(lim.angle_max[1]) ** 2  # θ ≤ θmax < π/2 on D(L)
    sin2 = jnp.minimum(jnp.sin(a0) ** 2, jnp.sin(lim.angle_max) ** 2)  # |a| in (a0, amax), amax < π
    angles = k / (2.0 * (k + 2.0)) * l**2 * sin2 * jnp.stack([1.0, 1.0, c2])
    speeds = jnp.full(3, 0.5 * speed_tol**2)
    rates = jnp.full(3, 0.5 * rate_tol**2)
    return floor + jnp.concatenate([jnp.atleast_1d(k * 0.5 * r**2), speeds, rates, angles])


def settle_time_bound(L0, params: Params, **tolerances) -> jax.Array:
    """Earliest time (s, after the state with L = L0) any trajectory can be in the settled set:
    max(0, (L0 − L_Σ)/R) by the band; 0 (no bound) where Σ is not inside D(L) (L_Σ = inf: an infinite
    time would claim "never settles", which the band does not prove)."""
    ls = settled_level(params, **tolerances)
    gap = L0 * _DOWN - ls
    return jnp.where(jnp.isfinite(ls), jnp.maximum(gap, 0.0) / dissipation_rate_bound(params) * _DOWN, 0.0)


def reach_time_bound(x0, params: Params, *, radius=None) -> jax.Array:
    """Earliest time (s) the centre can be within ``radius`` (default r_τ) of the target, from the
    velocity bounds alone: each axis must close |e_i| − r at |vel_i| < vmax_i, and the distance
    |e| − r at a speed below |(vmax, wmax, umax)|."""
    r = params.target.radius if radius is None else jnp.asarray(radius)
    e = jnp.abs(jnp.asarray(x0)[0:3] - params.target.tau)
    vm = params.limits.vel_max[0:3]
    per_axis = jnp.max((e - r) / vm)
    euclid = (jnp.sqrt(jnp.sum(e * e)) - r) / jnp.sqrt(jnp.sum(vm * vm))
    return jnp.maximum(jnp.maximum(per_axis, euclid), 0.0) * _DOWN


def target_barrier_floor(L0, t, params: Params, *, radius=None) -> jax.Array:
    """Lower bound on the barrier sum B at time t (s after L0) whenever the centre is within
    ``radius`` of the target: B ≥ (L0 − R t − V_max)/G_max with G ≤ r²/2 + ε² and
    V ≤ r²/2 + (r + 2l)² + ½Σ vmax² there. A large value means the vehicle cannot be in the target
    sphere at that time without some velocity or angle close to its bound (B ≤ Σ gain/margin)."""
    r = params.target.radius if radius is None else jnp.asarray(radius)
    lim, l = params.limits, params.physical.l
    vmax = 0.5 * r**2 + (r + 2.0 * l) ** 2 + 0.5 * jnp.sum(lim.vel_max**2)
    low, _ = lyapunov_band(L0, t, params)
    return jnp.maximum(low - vmax * _UP, 0.0) / ((0.5 * r**2 + params.gains.eps**2) * _UP) * _DOWN


class Certificate(NamedTuple):
    """What L proves about every trajectory from one initial state (no integration).

    Attributes:
        L0: L(x0), eq. (20).
        L_floor: inf of L over D(L) (ε²·B_min).
        barrier_floor: B_min, the smallest value of the barrier bracket on D(L).
        rate_bound: R = Σ δ_i vmax_i²: L(t) ≥ L0 − R·t (1/s × L units).
        L_lower_t1: certified lower bound on L(t1) (NaN without ``t1``).
        trap_radius: the distance to the target never exceeds this (m), for all t ≥ 0.
        trap_level: L at or below which the vehicle is trapped in the target sphere forever.
        min_S, min_D: margins S_s (3,), D_d (6,) never fall below these (eqs. 34–35).
        settled_level: upper bound L_Σ of L on the settled set (inf: no bound).
        settle_time_bound: no trajectory from x0 is settled before this time (s).
        reach_time_bound: no trajectory from x0 is within r_τ of the target before this time (s).
        cannot_settle_by_t1: ``settle_time_bound > t1`` (False without ``t1``).
        target_barrier_floor_t1: lower bound on B at t1 whenever the centre is within r_τ
            (NaN without ``t1``): large means no rest inside the target sphere at t1.
        t1: the horizon asked about (s; NaN if none).
    """

    L0: jax.Array
    L_floor: jax.Array
    barrier_floor: jax.Array
    rate_bound: jax.Array
    L_lower_t1: jax.Array
    trap_radius: jax.Array
    trap_level: jax.Array
    min_S: jax.Array
    min_D: jax.Array
    settled_level: jax.Array
    settle_time_bound: jax.Array
    reach_time_bound: jax.Array
    cannot_settle_by_t1: jax.Array
    target_barrier_floor_t1: jax.Array
    t1: jax.Array

    def __repr__(self) -> str:
        if np.ndim(self.L0) > 0:
            return f"Certificate(batch of {np.shape(self.L0)[0]}; L0 in [{np.min(self.L0):.4g}, {np.max(self.L0):.4g}])"
        f = lambda v: f"{float(v):.4g}"
        t1 = float(self.t1)
        tail = (
            f", L(t1={t1:g}) >= {f(self.L_lower_t1)}, cannot settle by t1: {bool(self.cannot_settle_by_t1)}"
            if np.isfinite(t1)
            else ""
        )
        return (
            f"Certificate(L0={f(self.L0)}, rate<={f(self.rate_bound)}/s, trap radius={f(self.trap_radius)} m, "
            f"settled-set L<={f(self.settled_level)}, settle time>={f(self.settle_time_bound)} s, "
            f"reach time>={f(self.reach_time_bound)} s{tail})"
        )

    def as_dict(self) -> dict:
        """JSON-ready dict (lists and floats; non-finite numbers as ``None``)."""
        return jsonable(self._asdict())


def certificate(x0, params: Params, t1=jnp.nan, **tolerances) -> Certificate:
    """Pure core of :func:`certify` for one state x0 (12,) (jit/vmap-able; no validation).

    ``tolerances`` are :func:`settled_level`'s keywords (radius, speed_tol, rate_tol, angle_tol_frac).
    """
    L0 = lyapunov(x0, params)
    t1 = jnp.asarray(t1, dtype=jnp.result_type(float))
    S, D = margin_floors(L0, params)
    settle = settle_time_bound(L0, params, **tolerances)
    radius = tolerances.get("radius")
    low, _ = lyapunov_band(L0, jnp.where(jnp.isfinite(t1), t1, 0.0), params)
    has_t1 = jnp.isfinite(t1)
    return Certificate(
        L0=L0,
        L_floor=lyapunov_floor(params),
        barrier_floor=barrier_floor(params),
        rate_bound=dissipation_rate_bound(params),
        L_lower_t1=jnp.where(has_t1, low, jnp.nan),
        trap_radius=trap_radius(L0, params),
        trap_level=trap_level(params.target.radius if radius is None else radius, params),
        min_S=S,
        min_D=D,
        settled_level=settled_level(params, **tolerances),
        settle_time_bound=settle,
        reach_time_bound=reach_time_bound(x0, params, radius=radius),
        cannot_settle_by_t1=has_t1 & (settle > t1),
        target_barrier_floor_t1=jnp.where(
            has_t1, target_barrier_floor(L0, jnp.where(has_t1, t1, 0.0), params, radius=radius), jnp.nan
        ),
        t1=t1,
    )


def certify(x0, params: Params, t1: float | None = None, **tolerances) -> Certificate:
    """Certificates for every trajectory from ``x0`` (12,) or a batch (n, 12), no integration.

    Args:
        x0: initial state(s) inside D(L), natural coordinates (eq. 5).
        params: :class:`~lbcs_jax.Params`, unbatched (shared by the batch).
        t1: optional horizon (s) for ``L_lower_t1``, ``cannot_settle_by_t1`` and
            ``target_barrier_floor_t1``.
        **tolerances: the settled set: ``radius`` (m, default r_τ), ``speed_tol`` (m/s),
            ``rate_tol`` (rad/s), ``angle_tol_frac`` (of each angle bound); defaults
            :data:`DEFAULT_TOLERANCES`.

    Returns:
        :class:`Certificate` (numpy arrays; a leading batch axis for a batch of states).

    Raises:
        ValueError: invalid params or states, a batch of parameter sets, an unknown or negative
            tolerance, or t1 < 0.
    """
    validate_params(params)
    require_one_set(params, "certify")
    x0 = validate_state(x0, params)
    tol = dict(DEFAULT_TOLERANCES)
    for k, v in tolerances.items():
        if k not in ("radius", *DEFAULT_TOLERANCES):
            raise ValueError(f"unknown tolerance {k!r}; valid: radius, {', '.join(DEFAULT_TOLERANCES)}")
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
        tol[k] = float(v)
    if tol["angle_tol_frac"] >= 1:
        raise ValueError(f"angle_tol_frac must be < 1 (a fraction of each angle bound), got {tol['angle_tol_frac']}")
    if t1 is not None and (isinstance(t1, bool) or not np.isfinite(float(t1)) or float(t1) < 0):
        raise ValueError(f"t1 must be a finite time >= 0, got {t1!r}")
    t = jnp.nan if t1 is None else float(t1)
    fn = jax.jit(lambda x: certificate(x, params, t, **tol))
    out = fn(x0) if np.ndim(x0) == 1 else jax.vmap(fn)(x0)
    return Certificate(*(np.asarray(a) for a in out))


def equilibrium(params: Params) -> jax.Array:
    """x_e of section V with the level attitude and ψ = 0: at the target, at rest, shape (12,).

    It is the only equilibrium of eq. (31) at the target: with ψ ≠ 0 the arms of V2 give
    f1 = l(cos ψ − 1 − sin ψ) ≠ 0.
    """
    return jnp.concatenate([params.target.tau, jnp.zeros(9)])


def linearize(x, params: Params) -> jax.Array:
    """Jacobian ∂ẋ/∂x of the closed loop (31) at ``x`` (12,), natural coordinates, by autodiff,
    shape (12, 12) (row: derivative of ẋ_i; eq. 5 order)."""
    return jax.jacfwd(closed_loop)(jnp.asarray(x), params)


CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw")
"""Channel names: (position, velocity) pairs x/v, y/w, z/u and (angle, rate) pairs φ/q, θ/p, ψ/r."""


class Modes(NamedTuple):
    """Linear modes of the closed loop at the equilibrium, sorted by decay rate (slowest first).

    Attributes:
        eigenvalues: complex (12,), 1/s.
        channel: the channel (:data:`CHANNELS`) of each mode: the one whose own 2×2 block has the
            nearest eigenvalue (the couplings between channels are of order l).
        damping_ratio: −Re λ/|λ| (1 for a real eigenvalue), (12,).
        natural_frequency: |λ|, rad/s (12,).
        time_constant: 1/|Re λ| (s; inf for Re λ = 0), (12,).
    """

    eigenvalues: np.ndarray
    channel: tuple
    damping_ratio: np.ndarray
    natural_frequency: np.ndarray
    time_constant: np.ndarray

    def __repr__(self) -> str:
        cols = (self.eigenvalues, self.channel, self.damping_ratio, self.time_constant)
        rows = [f"  {c:5s} λ={complex(lam):.4g}  ζ={z:.3g}  τ={tc:.3g} s" for lam, c, z, tc in zip(*cols, strict=True)]
        return "Modes(slowest first)\n" + "\n".join(rows)

    def as_dict(self) -> dict:
        """JSON-ready dict (eigenvalues as [re, im] pairs)."""
        lam = np.asarray(self.eigenvalues)
        return {
            "eigenvalues": [[float(v.real), float(v.imag)] for v in lam],
            "channel": list(self.channel),
            "damping_ratio": [float(v) for v in self.damping_ratio],
            "natural_frequency": [float(v) for v in self.natural_frequency],
            "time_constant": [float(v) if np.isfinite(v) else None for v in self.time_constant],
        }


def _match_channels(J: np.ndarray, lam: np.ndarray) -> list[int]:
    """Channel index of each eigenvalue of J: the channels' own 2×2 blocks (position/angle k with
    velocity/rate k + 6) have eigenvalues that the O(l) couplings only perturb, so each eigenvalue of J
    is matched to the nearest unused block eigenvalue (greedy over all pairs). Unlike eigenvector
    weights this stays well defined for repeated eigenvalues (x and y with equal gains)."""
    block = [(k, mu) for k in range(6) for mu in np.linalg.eigvals(J[np.ix_([k, k + 6], [k, k + 6])])]
    pairs = sorted((abs(lam[i] - mu), i, j) for i in range(len(lam)) for j, (_, mu) in enumerate(block))
    out, used_i, used_j = [0] * len(lam), set(), set()
    for _, i, j in pairs:
        if i not in used_i and j not in used_j:
            out[i] = block[j][0]
            used_i.add(i)
            used_j.add(j)
    return out


def certificate_report(cert: Certificate, md: Modes | None = None) -> str:
    """Multi-line plain-text account of one :class:`Certificate` (and its modes), for the CLI."""
    f = lambda v: f"{float(v):.6g}"
    t1 = float(cert.t1)
    lines = [
        f"  L(x0) = {f(cert.L0)}; L >= {f(cert.L_floor)} on D(L); -dL/dt < R = {f(cert.rate_bound)} /s",
        f"  trap: |position - target| <= {f(cert.trap_radius)} m for all t >= 0; "
        f"L <= {f(cert.trap_level)} would trap it within r_tau",
        f"  margins never below: S >= {np.min(cert.min_S):.3g}, D >= {np.min(cert.min_D):.3g}",
        f"  settled set (r_tau, 0.05 m/s, 0.05 rad/s, half the angle bounds): L <= {f(cert.settled_level)}",
        f"  no trajectory settles before t = {f(cert.settle_time_bound)} s; none is within r_tau before "
        f"t = {f(cert.reach_time_bound)} s",
    ]
    if np.isfinite(t1):
        verdict = "CANNOT be settled" if bool(cert.cannot_settle_by_t1) else "may be settled"
        lines.append(
            f"  at t1 = {t1:g} s: L >= {f(cert.L_lower_t1)}, so the vehicle {verdict} at t1; inside the target "
            f"sphere the barrier sum is >= {f(cert.target_barrier_floor_t1)} (some velocity or angle near its bound)"
        )
    if md is not None:
        lines.append("  linear modes at the target (slowest first):")
        for lam, c, z, tc in zip(md.eigenvalues, md.channel, md.damping_ratio, md.time_constant, strict=True):
            lines.append(f"    {c:5s} lambda = {complex(lam):.4g}, damping {z:.3g}, time constant {tc:.3g} s")
    return "\n".join(lines)


def modes(params: Params) -> Modes:
    """Eigenvalues, damping ratios and time constants of the closed loop linearized at
    :func:`equilibrium`, with the channel each mode lives in (numpy; not jit-able).

    Near the target the channels are coupled only through terms of order l (the arms of V2); the
    x channel, for example, is λ² + (δ1/f4)·λ + (3 + B_min)/f4 ≈ 0 up to them (docs/certificates.md).
    """
    validate_params(params)
    require_one_set(params, "modes")
    J = np.asarray(linearize(equilibrium(params), params))
    if not np.isfinite(J).all():  # np.linalg.eigvals would say only "Array must not contain infs or NaNs"
        raise ValueError(
            "the closed loop's linearization at the target is not finite: its terms overflow float64 "
            "(a limit or gain too far from 1)"
        )
    lam = np.linalg.eigvals(J)
    ch = tuple(CHANNELS[k] for k in _match_channels(J, lam))
    mag = np.abs(lam)
    zeta = np.where(mag > 0, -lam.real / np.where(mag > 0, mag, 1.0), 1.0)
    with np.errstate(divide="ignore"):
        tc = np.where(lam.real != 0, 1.0 / np.abs(lam.real), np.inf)
    order = np.argsort(-tc, kind="stable")
    return Modes(
        eigenvalues=lam[order],
        channel=tuple(ch[i] for i in order),
        damping_ratio=zeta[order],
        natural_frequency=mag[order],
        time_constant=tc[order],
    )
