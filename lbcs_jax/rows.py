"""The rows of a sweep: one :class:`SweepResult` per sample, reduced from its trajectory inside the
compiled call (:func:`trajectory_row`), with the certificate columns of :mod:`lbcs_jax.certify`.

:data:`ROW_SCHEMA` is the revision of how a row is computed; the chunk store
(:mod:`lbcs_jax.chunk_store`) puts it in every sweep folder's fingerprint.
"""

import csv
import io
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .certify import (
    dissipation_rate_bound,
    reach_time_bound,
    rest_level,
    settle_time_bound,
    settled_level,
    trap_level,
)
from .formulation import FORMULATIONS
from .outcomes import CONVERGED, MAX_STEPS, NOT_CONVERGED, OUTCOMES, UNRESOLVED
from .params import STATE_NAMES
from .simulate import Settings, first_saved_time
from .store import atomic_write_text

ROW_SCHEMA = 10
"""Revision of how a :class:`SweepResult` row is computed; part of every sweep folder's fingerprint, so
chunks written by code that computed rows differently are recomputed instead of mixed in (3: the
certificate columns, with settle restarts only above the settled level and ``misses_target``; 4: the
``None`` step-control fields mean each solver's measured default, :func:`~lbcs_jax.simulate.step_control`,
where ``newton_*`` = None meant the step's own tolerances before; 5: ``modelled_from``, the mirror model's
start, which also ends ``trusted_until``; 6: a sample a verification labelled ``unresolved`` is trusted up
to its ``parted_at``, was nowhere; 7: ``L_trusted_until``, the trap and the band read L up to where the
two runs' L part, and a parted sample's ``trusted_until`` is the last saved time before the parting, was
that time itself; 8: where the partner's mirror model took over while the sample still integrated, the
sample's positions from there are unconfirmed, a parting, were trusted up to its own model's start; 9: the
vector field's sin, cos and tanh from :mod:`~lbcs_jax.elementary`, rows equal to rounding only; 10: the
crossing solvers in persistent lanes, :mod:`~lbcs_jax.crossing_lanes`, rows equal to rounding only)."""


class SweepResult(NamedTuple):
    """One row per sample (leading axis n); numpy arrays after :func:`sweep`.

    Attributes:
        outcome: index into :data:`~lbcs_jax.OUTCOMES` (n,).
        reach_time: first saved time with |position − τ| ≤ r_τ, s (n,); NaN if never.
        final_distance: |position − τ| where the integration ended, m (n,).
        t_end: where the integration ended, s (n,).
        max_angle_frac: max |φ|, |θ|, |ψ| over the saved times as fractions of their bounds (n, 3).
        max_vel_frac: max |v|, |w|, |u|, |q|, |p|, |r| as fractions of their bounds (n, 6).
        min_S: min of S1, S2, S3 over the saved times (n, 3).
        min_D: min of D1..D6 over the saved times (n, 6), from the internal state.
        L0, LT: L at the first and last reached saved time (n,).
        n_L_increases: number of saved intervals over which L rose above its running minimum
            by more than the tolerance of ``Settings`` (n,).
        max_L_rise: largest rise of L above its running minimum (n,).
        num_steps: solver steps (n,).
        solver_result: diffrax result code (n,).
        parted_at: with verification, where the two integrations part (n,); NaN otherwise.
        trusted_until: the integration is trusted on [0, trusted_until] (s, n): t_end for
            ``converged``/``not_converged``/``max_steps`` (a stall is a step cap, not an accuracy
            failure), where verification parted the last saved time before ``parted_at``, never past
            ``modelled_from`` where the mirror model took over (also for the model's own
            ``unresolved``); 0 for every other label.
        L_trusted_until: the same for L alone, cut at the verification's ``L_parted_at`` instead of
            ``parted_at`` (s, n): the trap and the band read L, which two runs often confirm long
            after their positions part.
        trapped_time: first saved time ≤ ``L_trusted_until`` at which L ≤ the trap level of r_τ
            (:func:`~lbcs_jax.certify.trap_level`; L inflated by the ``lyap_*`` tolerances, by
            ``verify_L_rtol`` where that is wider and the row was verified), so the
            vehicle stays within r_τ for all later time; 0 when L(x0) already is; NaN if never (n,).
        rest_time: first saved time ≤ ``L_trusted_until`` at which L (inflated as for the trap) ≤ the
            rest level (:func:`~lbcs_jax.certify.rest_level`), so the vehicle is settled (the
            ``converged`` tolerances) then and for all later time; 0 when L(x0) already is; NaN if never
            (n,).
        settle_bound: no trajectory is in the settled set (the ``converged`` tolerances) before this
            time, s (n,): the band of :mod:`lbcs_jax.certify` restarted at every saved time up to
            ``L_trusted_until`` (L deflated by the ``lyap_*`` tolerances), or from x0 alone.
        settle_bound_x0: the same from L(x0) alone (no integration involved), s (n,).
        reach_bound: no trajectory is within r_τ before this time, from the velocity bounds, s (n,).
        modelled_from: with ``lateral="mirror"``, where the mirror model first replaced the lateral
            motion (s, n); NaN: never. ``trusted_until`` ends there: what follows rests on the model.
        closest_bound: a lower bound on the distance to the target over [0, ``trusted_until``], m (n,):
            between trusted saved times the centre moves at most |(vmax, wmax, umax)|·Δt; NaN if nothing
            is trusted.
        misses_target: ``closest_bound`` > r_τ: the trusted part of the run provably never comes within
            r_τ, between saved times included (n,), bool.
    """

    outcome: jax.Array
    reach_time: jax.Array
    final_distance: jax.Array
    t_end: jax.Array
    max_angle_frac: jax.Array
    max_vel_frac: jax.Array
    min_S: jax.Array
    min_D: jax.Array
    L0: jax.Array
    LT: jax.Array
    n_L_increases: jax.Array
    max_L_rise: jax.Array
    num_steps: jax.Array
    solver_result: jax.Array
    parted_at: jax.Array
    closest_bound: jax.Array
    misses_target: jax.Array
    trusted_until: jax.Array
    L_trusted_until: jax.Array
    trapped_time: jax.Array
    rest_time: jax.Array
    settle_bound: jax.Array
    settle_bound_x0: jax.Array
    reach_bound: jax.Array
    modelled_from: jax.Array

    @property
    def label(self):
        return np.asarray(OUTCOMES, dtype=object)[np.asarray(self.outcome)]

    def __repr__(self) -> str:
        o = np.asarray(self.outcome)
        if o.ndim != 1:
            return f"SweepResult(outcome shape {o.shape})"
        counts = ", ".join(f"{OUTCOMES[i]}={int(np.sum(o == i))}" for i in range(len(OUTCOMES)) if np.any(o == i))
        return f"SweepResult({o.size} samples: {counts})"

    def to_columns(self) -> dict:
        """A flat per-sample table: name → 1-D numpy array (n,); vector fields become one column per
        component (``max_vel_frac.u``, ``min_D.D3``, ...), and ``label`` holds the outcome strings."""
        comps = {3: ("phi", "theta", "psi"), 6: STATE_NAMES[6:]}
        cols = {"sample": np.arange(np.asarray(self.outcome).shape[0]), "label": np.asarray(self.label, dtype=str)}
        for name, a in self._asdict().items():
            a = np.asarray(a)
            if a.ndim == 1:
                cols[name] = a
                continue
            names = ("S1", "S2", "S3") if name == "min_S" else ("D1", "D2", "D3", "D4", "D5", "D6")
            names = names if name in ("min_S", "min_D") else comps[a.shape[1]]
            for j, c in enumerate(names):
                cols[f"{name}.{c}"] = a[:, j]
        return cols

    def to_csv(self, path, *, x0s=None) -> Path:
        """Write :meth:`to_columns` (and, with ``x0s`` (n, 12), the initial states ``x0.x`` ... ``x0.r``)
        as CSV, atomically; returns the path. Floats keep 17 significant digits; NaN is written ``nan``."""
        cols = self.to_columns()
        if x0s is not None:
            x0s = np.asarray(x0s)
            if x0s.shape != (cols["sample"].size, 12):
                raise ValueError(f"x0s must have shape ({cols['sample'].size}, 12), got {x0s.shape}")
            cols.update({f"x0.{c}": x0s[:, j] for j, c in enumerate(STATE_NAMES)})
        buf = io.StringIO(newline="")
        w = csv.writer(buf)
        w.writerow(list(cols))
        text = [[repr(float(v)) for v in a] if a.dtype.kind == "f" else a.tolist() for a in cols.values()]
        w.writerows(zip(*text, strict=True))
        atomic_write_text(path, buf.getvalue())
        return Path(path)

    def plot(self):
        """Outcome counts, final distances and reach times of the samples in one matplotlib ``Figure``
        (:func:`lbcs_jax.plotting.plot_sweep_rows`)."""
        # Imported here, not at the top: plotting needs matplotlib, which a sweep does not.
        from .plotting import plot_sweep_rows

        return plot_sweep_rows(self)


def _trusted_until(traj, v, trusted_label, parted_at):
    """The last trusted time, s: ``t_end`` for a trusted label, the last saved time before
    ``parted_at`` where a verification parted (the saved time of the parting is not trusted), never
    past ``modelled_from``; 0 (x0 alone) for an untrusted label."""
    before = jnp.where(v & (traj.ts < parted_at), traj.ts, traj.ts[0])  # x0 is exact: never before it
    until = jnp.where(jnp.isnan(parted_at), traj.t_end, jnp.minimum(traj.t_end, jnp.max(before)))
    until = jnp.where(trusted_label, until, 0.0)
    return jnp.where(jnp.isfinite(traj.modelled_from), jnp.minimum(until, traj.modelled_from), until)


def certified_columns(traj, params, settings: Settings, L, v, dist) -> dict:
    """The certificate columns of a row (:mod:`lbcs_jax.certify`) from the saved L (n_save,), the
    saved times reached ``v`` (n_save,) and the distances to the target (n_save,); pure.

    Public so that the certificates can be checked on made-up trajectories without an integration."""
    s = settings
    ts = traj.ts
    # "unresolved" passed the run's own checks too (the mirror model's, or a verification's: it relabels
    # only converged / not_converged): trusted up to the model and up to where the partner parts
    trusted_label = jnp.isin(traj.outcome, jnp.asarray([CONVERGED, NOT_CONVERGED, MAX_STEPS, UNRESOLVED]))
    until = _trusted_until(traj, v, trusted_label, traj.parted_at)
    ok = v & jnp.isfinite(L) & (ts <= until)
    # The trap and the band read L alone, which a verification confirms on its own (often for much
    # longer than the positions): trusted up to where the two runs' L part.
    L_until = _trusted_until(traj, v, trusted_label, traj.L_parted_at)
    ok_L = v & jnp.isfinite(L) & (ts <= L_until)
    # The saved L is accurate to the integration's tolerance, not to rounding: widen it by the
    # same tolerance that the L-non-increase check uses, in the direction that weakens the claim;
    # with a verification, by the tolerance to which the partner confirmed it where that is wider.
    verified = jnp.isfinite(traj.verify_max_diff) | jnp.isfinite(traj.parted_at) | jnp.isfinite(traj.L_parted_at)
    rtol = jnp.where(verified, jnp.maximum(s.lyap_rtol, s.verify_L_rtol), s.lyap_rtol)
    slack = s.lyap_atol + rtol * jnp.abs(L)
    trapped = ok_L & (L + slack <= trap_level(params.target.radius, params))
    L0 = L[0]
    trapped_x0 = L0 <= trap_level(params.target.radius, params)
    trapped_time = jnp.where(trapped_x0, 0.0, first_saved_time(ts, trapped))
    tols = dict(speed_tol=s.speed_tol, rate_tol=s.rate_tol, angle_tol_frac=s.angle_tol_frac)
    c_rest = rest_level(params, **tols)
    rest = ok_L & (L + slack <= c_rest)
    rest_time = jnp.where(L0 <= c_rest, 0.0, first_saved_time(ts, rest))
    ls = settled_level(params, radius=None, **tols)
    R = dissipation_rate_bound(params)
    bound0 = settle_time_bound(L0, params, **tols)
    # From a state with L > L_Σ the band rules out the settled set for (L − L_Σ)/R more seconds; a state
    # with L ≤ L_Σ rules out nothing (not even its own time).
    above = ok_L & jnp.isfinite(ls) & (L - slack > ls)
    restart = jnp.where(above, ts + (L - slack - ls) / R, 0.0)
    # Between two trusted saved times the centre moves at most |vmax_{1:3}|·Δt, so it cannot have been
    # closer to the target than ½(d_k + d_{k+1} − |vmax_{1:3}|·Δt) there.
    cell = ok[:-1] & ok[1:]
    speed = jnp.linalg.norm(params.limits.vel_max[0:3])
    low = 0.5 * (dist[:-1] + dist[1:] - speed * (ts[1:] - ts[:-1]))
    closest = jnp.min(jnp.where(cell, low, jnp.inf))
    closest = jnp.where(jnp.any(ok), jnp.minimum(closest, dist[0]), jnp.nan)
    return dict(
        closest_bound=closest,
        misses_target=closest > params.target.radius,
        trusted_until=until,
        L_trusted_until=L_until,
        trapped_time=trapped_time,
        rest_time=rest_time,
        settle_bound=jnp.maximum(bound0, jnp.max(restart)),
        settle_bound_x0=bound0,
        reach_bound=reach_time_bound(traj.xs[0], params),
        modelled_from=traj.modelled_from,
    )


def trajectory_row(traj, params, settings: Settings) -> SweepResult:
    """One :class:`SweepResult` row (the per-sample metrics and certificate columns a sweep stores) from a
    single :class:`~lbcs_jax.Trajectory`, verified or not, integrated with ``settings``; pure (vmap it
    over a batch)."""
    form = FORMULATIONS[settings.formulation]
    v = traj.valid
    e = jax.vmap(form.position_error, (0, None))(traj.ys, params)
    dist = jnp.where(v, jnp.linalg.norm(e, axis=-1), jnp.inf)
    inside = dist <= params.target.radius
    reach = first_saved_time(traj.ts, inside)
    margins = jax.vmap(form.margins, (0, None))(traj.ys, params)
    margins = jnp.where(v[:, None], margins, jnp.inf)
    xs = jnp.where(v[:, None], traj.xs, 0.0)
    max_ang = jnp.max(jnp.abs(xs[:, 3:6]), axis=0) / params.limits.angle_max
    max_vel = jnp.max(jnp.abs(xs[:, 6:12]), axis=0) / params.limits.vel_max
    L = traj.L
    last = jnp.maximum(jnp.sum(v) - 1, 0)
    Lf = jnp.where(v, L, jnp.inf)
    run_min = jax.lax.cummin(Lf)
    rise = jnp.where(v & jnp.isfinite(L), L - run_min, 0.0)
    n_inc = jnp.sum(rise > settings.lyap_atol + settings.lyap_rtol * jnp.abs(run_min))
    return SweepResult(
        outcome=traj.outcome,
        reach_time=reach,
        final_distance=traj.final_distance,
        t_end=traj.t_end,
        max_angle_frac=max_ang,
        max_vel_frac=max_vel,
        min_S=jnp.min(margins[:, 0:3], axis=0),
        min_D=jnp.min(margins[:, 3:9], axis=0),
        L0=L[0],
        LT=L[last],
        n_L_increases=n_inc.astype(jnp.int32),
        max_L_rise=traj.max_L_rise,
        num_steps=traj.num_steps,
        solver_result=traj.solver_result,
        parted_at=traj.parted_at,
        **certified_columns(traj, params, settings, L, v, dist),
    )
