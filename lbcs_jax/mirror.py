"""The lateral motion through a target crossing: its action, and the mirror law it implies.

docs/numerics.md, section 2 ("The lateral action through the crossing"), derives it: with the
vertical speed at its bound, each lateral channel k (x with v, y with w) is a Hamiltonian oscillator
in (e_k, P_k), P_k = vel_k + γ_k G ∫ dvel/D_k², whose energy is its part of L (eq. 20); its action
changes at a rate ∝ dG/dt plus the damping δ_k vel_k², so as a function of G it is the same on the
way in and on the way out of a symmetric crossing: **after the crossing, the lateral energy at a given
G equals the energy before it at that G**, less what the damping removes in between. Only the energy
is constrained, not the phase. The law needs the vertical channel to pass symmetrically (u at its
bound, D3/G the same at equal G on both sides); :func:`mirror_check` tests that premise too and says
"not applicable" where it fails. Converged runs keep the law to ≤ 1.3 % (ε = 1e-3 … 1e-6, both crossing
solvers at rtol 1e-10; docs/numerics.md); ``tests/test_mirror.py`` checks one of them (ε = 1e-3).

The second half of the module is the law as a model, the ``lateral="mirror"`` mode of the crossing
solver (docs/numerics.md, section 5): on a passage along one axis at its speed bound, the lateral part
is set aside on entry into a small ball around the target (:func:`set_aside`), held at rest inside
(:func:`freeze_lateral`), and put back on leaving as the time-reversal image carrying the energy set
aside (:func:`put_back`); :class:`Passages` records what it did.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .formulation import FORMULATIONS
from .lyapunov import arms_from_error
from .params import Params

DEFAULT_G_RANGE = (0.01, 0.5)
"""G window (m²) of the samples compared: 0.14–1 m from the target, where the oscillation is well
established and each saved sample is within ≈ 2 % of its cycle's energy (measured)."""

PREMISE_RTOL = 0.01
"""The vertical channel counts as symmetric when D3/G at equal G after the crossing is within this
of its value before (on Table 1 crossings it is the invariant C of docs/numerics.md, (N1))."""


def lateral_energies_from_parts(e, angles, vel, S, D, params: Params) -> jax.Array:
    """The parts of L (eq. 20) owned by the two lateral channels, L − L|_{e_k = 0, vel_k = 0} for
    k = x (with v) and y (with w), written term by term so that no cancellation of L ≈ 1e6 occurs:
    ½(3 + B) e_k² + e_k (r_k + r_{k+3}) + ½ vel_k² + G0_k γ_k vel_k² / (2 D_k D_k(0)), with r the arms'
    l-terms (eq. 8), G0_k = G − ½ e_k², D_k(0) = ½ vmax_k².

    Args:
        e: position error (3,), m; angles (3,), rad; vel: velocities (6,); S (3,), D (6,): the margins.
        params: :class:`~lbcs_jax.Params`.

    Returns:
        (2,), L's units.
    """
    gn = params.gains
    r = arms_from_error(jnp.zeros(3), angles, params.physical.l)
    G = 0.5 * jnp.sum(e * e) + gn.eps**2
    B = jnp.sum(gn.xi / S) + jnp.sum(gn.gamma / D)
    ek, vk, Dk = e[0:2], vel[0:2], D[0:2]
    D0 = 0.5 * params.limits.vel_max[0:2] ** 2
    G0 = G - 0.5 * ek * ek
    return (
        0.5 * (3.0 + B) * ek * ek
        + ek * (r[0:2] + r[3:5])
        + 0.5 * vk * vk
        + G0 * gn.gamma[0:2] * vk * vk / (2 * Dk * D0)
    )


def lateral_energies(y: jax.Array, params: Params, *, formulation: str = "barrier") -> jax.Array:
    """:func:`lateral_energies_from_parts` at the internal state ``y`` (12,) of ``formulation`` (its
    margins carry the digits that ``vmax − |vel|`` loses near a bound). Shape (2,)."""
    form = FORMULATIONS[formulation]
    x = form.from_internal(y, params)
    m = form.margins(y, params)
    return lateral_energies_from_parts(form.position_error(y, params), x[3:6], x[6:12], m[0:3], m[3:9], params)


def _check_quantities(y, params, formulation):
    """(lateral energies (2,), G, D3/G) at the internal state ``y``, the parts computed once."""
    form = FORMULATIONS[formulation]
    x, m, e = form.from_internal(y, params), form.margins(y, params), form.position_error(y, params)
    G = 0.5 * jnp.sum(e * e) + params.gains.eps**2
    return lateral_energies_from_parts(e, x[3:6], x[6:12], m[0:3], m[3:9], params), G, m[5] / G


_BATCHED = {
    name: jax.jit(jax.vmap(lambda y, p, f=name: _check_quantities(y, p, f), (0, None))) for name in FORMULATIONS
}


class MirrorCheck(NamedTuple):
    """The mirror law at one crossing.

    Attributes:
        t_cross: saved time of the closest approach, s.
        g: G at the compared samples after the crossing (n,), m².
        ratio: lateral energy after / before at the same G (n, 2), per axis (x, y); 1 where both are
            at or below ``energy_atol``, inf where only the one after is.
        floor: the lowest ratio the damping allows over the time Δt between the two samples,
            max(1 − δ_k vmax_k² Δt / E_before, exp(−2 δ_k Δt)) (n, 2), ≤ 1.
        c_ratio: (D3/G) after / before at the same G (n,): the premise (a symmetric vertical passage).
        applicable: the premise holds (every |c_ratio − 1| ≤ :data:`PREMISE_RTOL`) and there are samples.
        kept: with ``applicable``, every ratio within [floor·(1 − rtol), 1 + rtol]; else None.
        reason: why the check is not applicable ("" when it is).
    """

    t_cross: float
    g: np.ndarray
    ratio: np.ndarray
    floor: np.ndarray
    c_ratio: np.ndarray
    applicable: bool
    kept: bool | None
    reason: str

    def __repr__(self):
        if not self.applicable:
            return f"MirrorCheck(t_cross={self.t_cross:.4g} s, not applicable: {self.reason})"
        span = f"{np.min(self.ratio):.3g}…{np.max(self.ratio):.3g}"
        return f"MirrorCheck(t_cross={self.t_cross:.4g} s, ratio {span}, kept={self.kept})"


_MONOTONE_SLACK = 1e-6  # relative: equal-G samples of a symmetric grid must not be dropped by rounding


def _branch(G, i, step, g_max):
    """Indices from i (exclusive) along ``step`` while G rises (to a relative slack) and stays ≤ g_max."""
    out, j = [], i + step
    while 0 <= j < G.size and G[j] > G[j - step] * (1 - _MONOTONE_SLACK) and G[j] <= g_max:
        out.append(j)
        j += step
    return np.asarray(out, int)


def _compare(ts, G, E, C, pre, post, params, rtol, energy_atol):
    order = np.argsort(G[pre], kind="stable")
    g_pre, t_pre, e_pre, c_pre = G[pre][order], ts[pre][order], E[pre][order], C[pre][order]
    slack = 1e-3  # np.interp clamps: a sample this close outside the range (the lateral offsets differ) counts
    post = post[(G[post] >= g_pre[0] * (1 - slack)) & (G[post] <= g_pre[-1] * (1 + slack))]
    g = G[post]
    lg, lgp = np.log(g), np.log(g_pre)
    before = np.stack([np.interp(lg, lgp, e_pre[:, k]) for k in range(2)], axis=1)
    c_ratio = C[post] / np.interp(lg, lgp, c_pre)
    dt = (ts[post] - np.interp(lg, lgp, t_pre))[:, None]
    after = E[post]
    small_b, small_a = np.abs(before) <= energy_atol, np.abs(after) <= energy_atol
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(small_b, np.where(small_a, 1.0, np.inf), after / before)
        # damping removes δ_k vel_k² ≤ δ_k min(vmax_k², 2E) a second (E ≥ ½ vel_k²): two lower bounds
        delta = np.asarray(params.gains.delta)[:2]
        by_bound = 1.0 - delta * np.asarray(params.limits.vel_max)[:2] ** 2 * dt / before
        floor = np.where(small_b, 1.0, np.minimum(1.0, np.maximum(by_bound, np.exp(-2.0 * delta * dt))))
    return g, ratio, floor, c_ratio


def _one_crossing(ts, G, E, C, i, params, g_range, rtol, energy_atol):
    g_lo, g_hi = g_range
    pre, post = _branch(G, i, -1, g_hi), _branch(G, i, +1, g_hi)
    pre, post = pre[G[pre] >= g_lo], post[G[post] >= g_lo]
    empty = np.zeros((0, 2))
    if pre.size < 2 or post.size < 1:
        reason = f"fewer than 2 saved samples before or 1 after with G in [{g_lo:g}, {g_hi:g}] m²"
        return MirrorCheck(float(ts[i]), np.zeros(0), empty, empty, np.zeros(0), False, None, reason)
    g, ratio, floor, c_ratio = _compare(ts, G, E, C, pre, post, params, rtol, energy_atol)
    if g.size == 0:
        reason = "no sample after the crossing within the G range of the samples before it"
        return MirrorCheck(float(ts[i]), g, ratio, floor, c_ratio, False, None, reason)
    if np.any(np.isnan(ratio)) or not np.all(np.isfinite(c_ratio)):
        return MirrorCheck(float(ts[i]), g, ratio, floor, c_ratio, False, None, "non-finite energies or margins")
    if np.any(np.abs(c_ratio - 1) > PREMISE_RTOL):
        reason = f"the vertical passage is not symmetric: D3/G after/before {np.min(c_ratio):.3g}–{np.max(c_ratio):.3g}"
        return MirrorCheck(float(ts[i]), g, ratio, floor, c_ratio, False, None, reason)
    kept = bool(np.all((ratio >= floor * (1 - rtol)) & (ratio <= 1 + rtol)))
    return MirrorCheck(float(ts[i]), g, ratio, floor, c_ratio, True, kept, "")


def mirror_check(
    tr, params: Params, *, formulation="barrier", g_range=DEFAULT_G_RANGE, rtol=0.2, energy_atol=1e-9
) -> list[MirrorCheck]:
    """Check the mirror law at every target crossing of a saved trajectory (numpy; not jit-able).

    A crossing is a saved local minimum of G below ``g_range[0]``; the samples compared are the
    monotone run of saved samples on each side with G in ``g_range``; the energy before is interpolated
    (in log G) at each G after. Energies and D3/G come from ``tr.ys`` (exact margins).

    Args:
        tr: a :class:`~lbcs_jax.Trajectory` (unbatched); its save grid must resolve the approach
            (a few samples inside 1 m of the target on each side).
        params: :class:`~lbcs_jax.Params`.
        formulation: the one ``tr`` was integrated in (its ``ys`` are in those coordinates).
        g_range: (G_lo, G_hi), m².
        rtol: relative band around [floor, 1] (per-sample scatter is ≈ 2 % on converged runs).
        energy_atol: energies at or below this are "no lateral motion" (L's units).

    Returns:
        One :class:`MirrorCheck` per crossing, in time order; those that cannot be checked say why.
    """
    valid = np.asarray(tr.valid)
    ts, ys = np.asarray(tr.ts)[valid], np.asarray(tr.ys)[valid]
    E, G, C = (np.asarray(a) for a in _BATCHED[formulation](jnp.asarray(ys), params))
    out = []
    for i in range(1, G.size - 1):
        if G[i] < g_range[0] and G[i] <= G[i - 1] and G[i] < G[i + 1]:
            out.append(_one_crossing(ts, G, E, C, i, params, g_range, rtol, energy_atol))
    return out


# --- The mirror model as a solver mode (crossing.solve with ``mirror_radius``) ----------------------

DEFAULT_RADIUS = 0.1
"""Radius of the ball inside which the mirror model replaces the lateral motion, m (measured on scenario 1:
outside it the full integration costs ≈ 2.5e5 steps over 300 s; docs/numerics.md, section 5)."""

APPROACH_RTOL = 0.1
"""A passage is modelled only where it enters the ball along one axis: the offset across that axis, and
the largest one its lateral energy can reach (:func:`across_amplitude`), ≤ this × the radius (the law's
premise; elsewhere the full integration goes on)."""


MODELLED_AXIS = 2
"""Only vertical passages are modelled: the law is derived (docs/numerics.md, section 2) and measured for
the lateral channels x, y across a vertical approach (light damping δ1, δ2). Across a lateral approach
one of the two channels would be the vertical one, overdamped with Table 1's δ3 = 1000, whose energy a
passage removes rather than keeps."""

APPROACH_SPEED_FRAC = 0.999
"""…and at its speed bound: the speed along the axis, towards the target, ≥ this × its bound (the law's
premise is a passage with that speed pinned; a slow, settling approach is integrated in full, where it
is cheap)."""


class Passages(NamedTuple):
    """What the mirror model did along one integration (arrays; batched under ``vmap``).

    Attributes:
        count: ball passages whose lateral motion the model replaced (entries), int.
        first: time of the first entry, s (inf: none) — the lateral phase after it is modelled.
        asymmetric: some passage left the ball with D_a/G (a: the approach axis) differing from its
            entry value by more than :data:`PREMISE_RTOL` (the law's premise failed there), bool.
        inside_end: the integration ended inside a ball (its lateral state is set aside), bool.
    """

    count: jax.Array
    first: jax.Array
    asymmetric: jax.Array
    inside_end: jax.Array


def approach(y: jax.Array, params: Params, form) -> tuple:
    """At the internal state ``y``: (distance |e| (m), its rate (m/s), the approach axis a (the largest
    |e_k|), the offset across it |e − e_a â| (m))."""
    e = form.position_error(y, params)
    vel = form.from_internal(y, params)[6:9]
    d2 = jnp.sum(e * e)
    d = jnp.sqrt(d2)
    axis = jnp.argmax(jnp.abs(e))
    across = jnp.sqrt(jnp.maximum(d2 - e[axis] ** 2, 0.0))
    return d, jnp.dot(e, vel) / jnp.where(d > 0, d, 1.0), axis, across


def axial(y: jax.Array, axis, across, radius, params: Params, form) -> jax.Array:
    """Whether a passage entering the ball of ``radius`` at ``y`` is one the model applies to: along
    ``axis``, the vertical one (:data:`MODELLED_AXIS`), with the offset ``across`` it ≤
    :data:`APPROACH_RTOL` × radius, at its speed bound towards the target (:data:`APPROACH_SPEED_FRAC`)."""
    e_a = form.position_error(y, params)[axis]
    vel_a = form.from_internal(y, params)[6 + axis]
    pinned = -jnp.sign(e_a) * vel_a >= APPROACH_SPEED_FRAC * params.limits.vel_max[axis]
    return (axis == MODELLED_AXIS) & (across <= APPROACH_RTOL * radius) & pinned


def across_amplitude(y: jax.Array, aside, params: Params, form) -> jax.Array:
    """The largest offset across the approach axis that the lateral part ``aside`` of L can reach at the
    state ``y``, sqrt(2·aside/(3 + B)) (m), B = Σ ξ_i/S_i + Σ γ_j/D_j: the part's e² term is ½(3 + B)e²
    (:func:`lateral_energies_from_parts`). An instantaneous offset can be near zero on a wide swing."""
    m = form.margins(y, params)
    B = jnp.sum(params.gains.xi / m[0:3]) + jnp.sum(params.gains.gamma / m[3:9])
    return jnp.sqrt(2.0 * jnp.maximum(aside, 0.0) / (3.0 + B))


def lateral_mask(axis) -> jax.Array:
    """(12,) 1 at the internal entries of the two channels across ``axis`` (their errors e_k and
    velocity coordinates η_k, k ≠ axis, in error coordinates), 0 elsewhere."""
    across = (jnp.arange(3) != axis).astype(float)
    return jnp.concatenate([across, jnp.zeros(3), across, jnp.zeros(3)])


def freeze_lateral(ydot: jax.Array, inside, axis) -> jax.Array:
    """``ydot`` (12,) with the rates of the channels across ``axis`` zeroed where ``inside``: inside a
    ball they are held at rest (without that the arms' coupling re-excites a relay there, ≈ 6e5 steps
    a ball)."""
    return ydot * jnp.where(inside, 1.0 - lateral_mask(axis), 1.0)


def set_aside(y: jax.Array, axis, params: Params, form) -> tuple:
    """Entry into a ball along ``axis``: (the state with the channels across it zeroed, their part
    (12,) (zero elsewhere), the part of L it carries, L(y) − L(zeroed), and D_a/G of the zeroed state)."""
    lateral = y * lateral_mask(axis)
    y0 = y - lateral
    aside = form.lyapunov(y, params) - form.lyapunov(y0, params)
    return y0, lateral, aside, d_over_g(y0, axis, params, form)


_TIME_REVERSAL = jnp.concatenate([jnp.ones(6), -jnp.ones(6)])  # errors kept, velocities negated


_ENERGY_ITERATIONS = 8  # secant steps on the scale (superlinear; the energy is ≈ quadratic in it)
ENERGY_RTOL = 1e-6
"""The exit state must carry the part set aside to this (relative); otherwise the passage counts as one
that broke the premise (:class:`Passages` ``asymmetric``)."""


def put_back(y: jax.Array, lateral: jax.Array, aside, params: Params, form) -> tuple:
    """Exit from a ball: the time-reversal image of the entry's lateral part (e kept, η negated), scaled so
    that the part of L it carries equals ``aside``, the part set aside at entry, added to ``y`` (lateral
    zeroed). At the entry's G that is the mirror law's energy; the image alone carries it only to the
    drift of the barrier sum B inside the ball (≤ 1 % by the premise, 5e-4 of the part on a Table 1 ROA
    start's lateral passages — more than the L check allows, and L cannot rise, eq. 29). The phase is
    *a* phase: the true one is not determined.

    Returns:
        (the state (12,), whether it carries ``aside`` to :data:`ENERGY_RTOL`).
    """
    image = lateral * _TIME_REVERSAL
    L0 = form.lyapunov(y, params)

    def excess(scale):
        return form.lyapunov(y + scale * image, params) - L0 - aside

    def secant(_, c):
        s0, f0, s1 = c
        f1 = excess(s1)
        step = jnp.where(f1 != f0, f1 * (s1 - s0) / jnp.where(f1 != f0, f1 - f0, 1.0), 0.0)
        return s1, f1, jnp.clip(s1 - step, 0.5 * s1, 2.0 * s1)

    one = jnp.ones((), y.dtype)
    f_one = excess(one)
    usable = (aside > 0) & (f_one + aside > 0)  # something to scale, and a part that carries energy
    first = jnp.where(usable, jnp.sqrt(jnp.where(usable, aside / (f_one + aside), 1.0)), one)
    _, _, scale = jax.lax.fori_loop(0, _ENERGY_ITERATIONS, secant, (one, f_one, first))
    scale = jnp.where(usable & jnp.isfinite(scale), scale, one)
    carried = jnp.abs(excess(scale)) <= ENERGY_RTOL * jnp.abs(aside) + 1e-12 * jnp.abs(L0)
    return y + scale * image, carried


def d_over_g(y: jax.Array, axis, params: Params, form) -> jax.Array:
    """D_a/G at the internal state ``y``: the velocity margin of the approach axis over G (eq. 21)."""
    e = form.position_error(y, params)
    return form.margins(y, params)[3 + axis] / (0.5 * jnp.sum(e * e) + params.gains.eps**2)
