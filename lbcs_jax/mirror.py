"""The lateral motion through a target crossing: its adiabatic invariant and the mirror law.

docs/numerics.md, section 2 ("The lateral action"), derives it: with the vertical speed at its bound,
each lateral channel k (x with v, y with w) is a Hamiltonian oscillator in (e_k, P_k),
P_k = vel_k + γ_k G ∫ dvel/D_k², whose energy is its part of L (eq. 20). G changes slowly on the
oscillator's period, and the action changes at a rate ∝ dG/dt plus the damping δ_k vel_k², so as a
function of G it is the same on the way in and on the way out: **after the crossing, the lateral energy
at a given G equals the energy before it at that G**, less what the damping δ_k vel_k² removes in between.
That holds whatever the lateral phase (which no integration resolves after a close crossing), so it
checks an integration through the crossing without relying on it. Checked on converged runs
(ε = 1e-3 … 1e-6, two Runge–Kutta pairs, two tolerances: within 2 %) in ``tests/test_mirror.py``.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .lyapunov import lyapunov
from .params import Params

DEFAULT_G_RANGE = (0.01, 0.5)
"""G window (m²) of the samples compared: 0.14–1 m from the target, where the oscillation is well
established and each saved sample is within ≈ 2 % of its cycle's energy (measured)."""


def lateral_energies(x: jax.Array, params: Params) -> jax.Array:
    """The parts of L (eq. 20) owned by the two lateral channels at the natural state ``x`` (12,):
    L(x) − L(x with e_k = 0 and vel_k = 0) for k = x (with v), y (with w). Shape (2,), L's units."""
    L = lyapunov(x, params)
    tau = params.target.tau
    no_x = x.at[0].set(tau[0]).at[6].set(0.0)
    no_y = x.at[1].set(tau[1]).at[7].set(0.0)
    return jnp.stack([L - lyapunov(no_x, params), L - lyapunov(no_y, params)])


_lateral_energies_batched = jax.jit(jax.vmap(lateral_energies, (0, None)))


class MirrorCheck(NamedTuple):
    """The mirror law at one crossing.

    Attributes:
        t_cross: saved time of the closest approach, s.
        g: G at the compared samples after the crossing (n,), m².
        ratio: lateral energy after / before at the same G (n, 2), per axis (x, y); 1 where both are
            below ``energy_atol``, inf where only the one after is.
        floor: the lowest ratio the damping allows over the time Δt between the two samples,
            max(1 − δ_k vmax_k² Δt / E_before, exp(−2 δ_k Δt)) (n, 2).
        kept: every ratio within [floor·(1 − rtol), 1 + rtol].
    """

    t_cross: float
    g: np.ndarray
    ratio: np.ndarray
    floor: np.ndarray
    kept: bool

    def __repr__(self):
        span = f"{np.min(self.ratio):.3g}…{np.max(self.ratio):.3g}" if self.ratio.size else "no samples"
        return f"MirrorCheck(t_cross={self.t_cross:.4g} s, ratio {span}, kept={self.kept})"


def _branch(G, i, step, g_max):
    """Indices from i (exclusive) along ``step`` while G rises and stays ≤ g_max."""
    out, j = [], i + step
    while 0 <= j < G.size and G[j] > G[j - step] and G[j] <= g_max:
        out.append(j)
        j += step
    return np.asarray(out, int)


def _compare(ts, G, E, pre, post, params, rtol, energy_atol):
    order = np.argsort(G[pre])
    g_pre, t_pre, e_pre = G[pre][order], ts[pre][order], E[pre][order]
    post = post[(G[post] >= g_pre[0]) & (G[post] <= g_pre[-1])]
    g = G[post]
    before = np.stack([np.interp(np.log(g), np.log(g_pre), e_pre[:, k]) for k in range(2)], axis=1)
    dt = (ts[post] - np.interp(np.log(g), np.log(g_pre), t_pre))[:, None]
    after = E[post]
    small_b, small_a = np.abs(before) <= energy_atol, np.abs(after) <= energy_atol
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(small_b, np.where(small_a, 1.0, np.inf), after / before)
        # damping removes δ_k vel_k² ≤ δ_k min(vmax_k², 2E) a second (E ≥ ½ vel_k²): two lower bounds
        delta = np.asarray(params.gains.delta)[:2]
        by_bound = 1.0 - delta * np.asarray(params.limits.vel_max)[:2] ** 2 * dt / before
        floor = np.where(small_b, 1.0, np.maximum(by_bound, np.exp(-2.0 * delta * dt)))
    kept = bool(np.all((ratio >= floor * (1 - rtol)) & (ratio <= 1 + rtol)))
    return g, ratio, floor, kept


def mirror_check(tr, params: Params, *, g_range=DEFAULT_G_RANGE, rtol=0.2, energy_atol=1e-9) -> list[MirrorCheck]:
    """Check the mirror law at every target crossing of a saved trajectory (numpy; not jit-able).

    A crossing is a saved local minimum of G below ``g_range[0]``; the samples compared are the
    monotone run of saved samples on each side with G in ``g_range``; the energy before is interpolated
    (in log G) at each G after.

    Args:
        tr: a :class:`~lbcs_jax.Trajectory` (unbatched); its save grid must resolve the approach
            (a few samples inside 1 m of the target on each side).
        params: :class:`~lbcs_jax.Params`.
        g_range: (G_lo, G_hi), m².
        rtol: relative band around [floor, 1] (per-sample scatter is ≈ 2 % on converged runs).
        energy_atol: energies at or below this are "no lateral motion" (L's units).

    Returns:
        One :class:`MirrorCheck` per crossing with samples on both sides, in time order.
    """
    valid = np.asarray(tr.valid)
    ts, xs = np.asarray(tr.ts)[valid], np.asarray(tr.xs)[valid]
    e = xs[:, :3] - np.asarray(params.target.tau)
    G = 0.5 * np.sum(e * e, axis=1) + float(params.gains.eps) ** 2
    E = np.asarray(_lateral_energies_batched(jnp.asarray(xs), params))
    g_lo, g_hi = g_range
    out = []
    for i in range(1, G.size - 1):
        if not (G[i] < g_lo and G[i] <= G[i - 1] and G[i] < G[i + 1]):
            continue
        pre, post = _branch(G, i, -1, g_hi), _branch(G, i, +1, g_hi)
        pre, post = pre[G[pre] >= g_lo], post[G[post] >= g_lo]
        if pre.size < 2 or post.size < 1:
            continue
        g, ratio, floor, kept = _compare(ts, G, E, pre, post, params, rtol, energy_atol)
        if g.size:
            out.append(MirrorCheck(float(ts[i]), g, ratio, floor, kept))
    return out
