"""Monte-Carlo sweeps: batched simulation over initial states and per-sample parameters,
region-of-attraction (ROA) estimates with confidence intervals, chunked, resumable and
spread over the local JAX devices.

Each fixed-shape chunk is one compiled call (one compilation serves every chunk): by default
persistent lanes (a lane whose sample is done takes the next one: :func:`~lbcs_jax.lanes.lane_solve`
for diffrax solvers, :func:`~lbcs_jax.crossing_lanes.lane_solve` for the crossing solvers), or with
``lanes=None`` one ``vmap`` of :func:`~lbcs_jax.simulate_batchable`. Each
sample is reduced to a row of :class:`SweepResult` inside the compiled function, so memory grows
with the number of samples (and the save grid of one chunk), not with all the trajectories. A
failing sample is a label in its row, never an exception for the batch.
"""

import json
import math
import os
import threading
import time
import warnings
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import crossing_lanes
from .certify import (
    dissipation_rate_bound,
    reach_time_bound,
    rest_level,
    settle_time_bound,
    settled_level,
    trap_level,
)
from .crossing_lanes import lane_solve as crossing_lane_solve
from .formulation import FORMULATIONS
from .lanes import lane_solve
from .params import STATE_NAMES, Params, validate_params, validate_state
from .questions import RESOLVED, answer_counts
from .questions import question_answers as question_answers
from .questions import question_summary as question_summary
from .questions import roa_summary as roa_summary
from .questions import wilson_interval as wilson_interval
from .simulate import (
    CONVERGED,
    CROSSING_SOLVERS,
    IMPLICIT_SOLVERS,
    MAX_STEPS,
    NOT_CONVERGED,
    OUTCOMES,
    UNRESOLVED,
    Settings,
    first_saved_time,
    simulate_batchable,
    verification_partner,
    verify_trajectories,
)
from .store import FolderLock, StoredFileError, StoredFileWarning, atomic_savez, fingerprint, load_npz

_answer = answer_counts  # the name under which tests of the answers read it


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
        import csv
        import io

        from .store import atomic_write_text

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


def _certified_rows(traj, params, settings: Settings, L, v, dist):
    """The certificate columns of a row (:mod:`lbcs_jax.certify`) from the saved L and distances; pure."""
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
        **_certified_rows(traj, params, settings, L, v, dist),
    )


def sweep_rows(
    x0s,
    params_batch: Params,
    t1,
    settings: Settings,
    *,
    verify: Settings | None = None,
    lanes: int | None = None,
    n_valid=None,
) -> SweepResult:
    """Pure batched core: one :class:`SweepResult` row per sample (jit-able).

    Args:
        x0s: initial states (n, 12), natural coordinates, inside D(L).
        params_batch: :class:`~lbcs_jax.Params` with a leading axis n on every leaf.
        t1: horizon, s (scalar).
        settings: :class:`~lbcs_jax.Settings` (static).
        verify: optional second :class:`~lbcs_jax.Settings` (static); see ``simulate(verify=...)``.
        lanes: ``None``: one vmapped :func:`~lbcs_jax.simulate_batchable` (every sample steps
            until the slowest is done). An int: that many persistent lanes (:func:`lane_engine`),
            each refilled with the next sample when its own is done (static). The mirror model
            (``lateral="mirror"``) runs groups of ``lanes`` samples vmapped, one group after the
            other: a group waits for its own slowest sample only.
        n_valid: with ``lanes``, only the first ``n_valid`` samples are integrated (may be traced);
            the rows after it are padding.
    """
    if lanes is not None and all(lane_engine(x) for x in _runs(settings, verify)):
        trs = [lane_engine(x)(x0s, params_batch, t1, x, lanes=lanes, n_valid=n_valid) for x in _runs(settings, verify)]
        return _rows_of(trs, params_batch, settings, verify)

    def one(x0, p):
        tr = simulate_batchable(x0, p, 0.0, t1, settings)
        if verify is not None:
            other = simulate_batchable(x0, p, 0.0, t1, verify)
            tr = verify_trajectories(tr, other, p, settings, verify)
        return trajectory_row(tr, p, settings)

    if lanes is None or x0s.shape[0] <= lanes:
        return jax.vmap(one)(x0s, params_batch)
    return _in_groups(jax.vmap(one), x0s, params_batch, lanes, n_valid)


def _runs(settings: Settings, verify: Settings | None) -> list:
    """The settings of the integrations a row needs: ``settings``, then ``verify`` if any."""
    return [x for x in (settings, verify) if x is not None]


def _rows_of(trs, params_batch: Params, settings: Settings, verify: Settings | None) -> SweepResult:
    """The rows of the lane engines' trajectories ``trs`` (of ``settings``, then of ``verify`` if any)."""
    tr = trs[0]
    if verify is not None:
        tr = jax.vmap(verify_trajectories, (0, 0, 0, None, None))(tr, trs[1], params_batch, settings, verify)
    return jax.vmap(trajectory_row, (0, 0, None))(tr, params_batch, settings)


def narrows_later(settings: Settings, verify: Settings | None, lanes: int | None, n: int) -> bool:
    """Whether :func:`sweep_rows` on chunks of ``n`` samples can run as :func:`sweep_rows_widest`, then
    :func:`sweep_rows_rest` only if a sample is still running: persistent lanes on every engine, one
    of them crossing lanes with a narrower width (:func:`lbcs_jax.crossing_lanes.widths`), which then
    compiles only when a straggler needs it."""
    engines = [lane_engine(x) for x in _runs(settings, verify)]
    if lanes is None or not all(engines) or crossing_lane_solve not in engines:
        return False
    return len(crossing_lanes.widths(min(lanes, n))) > 1


def sweep_rows_widest(x0s, params_batch: Params, t1, settings: Settings, *, verify=None, lanes: int, n_valid=None):
    """The lane engines of :func:`sweep_rows` (with :func:`narrows_later` options), crossing lanes at
    their widest width only, up to where a narrower width would take over (jit-able).

    Args:
        x0s, params_batch, t1, settings, verify, lanes, n_valid: as :func:`sweep_rows`'.

    Returns:
        ``(carry, pending)``: per engine (``settings``, then ``verify``) its
        :class:`~lbcs_jax.crossing_lanes.LaneCarry` or its finished trajectories, and whether a sample
        is still running (a bool array). Unless pending, :func:`sweep_rows_from` of ``carry`` gives
        :func:`sweep_rows`' rows, bitwise; else of :func:`sweep_rows_rest`'s carry.
    """
    carry, going = [], jnp.asarray(False)
    for x in _runs(settings, verify):
        if lane_engine(x) is crossing_lane_solve:
            c = crossing_lanes.lane_solve_widest(x0s, params_batch, t1, x, lanes=lanes, n_valid=n_valid)
            going = going | crossing_lanes.pending(c, n_valid)
        else:
            c = lane_engine(x)(x0s, params_batch, t1, x, lanes=lanes, n_valid=n_valid)  # done: kept as is
        carry.append(c)
    return tuple(carry), going


def sweep_rows_rest(x0s, params_batch: Params, t1, settings: Settings, *, carry, verify=None, lanes: int, n_valid=None):
    """:func:`sweep_rows_widest`'s ``carry``, made with these same arguments, with every sample done
    (jit-able): the crossing lanes go on at their narrower widths, the other engine's trajectories are
    kept."""
    out = []
    for x, c in zip(_runs(settings, verify), carry, strict=True):
        if lane_engine(x) is crossing_lane_solve:
            c = crossing_lanes.lane_solve_rest(x0s, params_batch, t1, x, carry=c, lanes=lanes, n_valid=n_valid)
        out.append(c)
    return tuple(out)


def sweep_rows_from(x0s, params_batch: Params, t1, settings: Settings, *, carry, verify=None, lanes: int, n_valid=None):
    """The rows (:class:`SweepResult`) of a ``carry`` of :func:`sweep_rows_widest` or
    :func:`sweep_rows_rest` whose samples are done (jit-able; ``x0s``, ``lanes`` and ``n_valid`` unused,
    taken for the same call as theirs)."""
    trs = [
        crossing_lanes.lane_trajectories(params_batch, t1, x, c) if lane_engine(x) is crossing_lane_solve else c
        for x, c in zip(_runs(settings, verify), carry, strict=True)
    ]
    return _rows_of(trs, params_batch, settings, verify)


def lane_engine(settings: Settings):
    """The persistent-lane engine of ``settings``: :func:`lbcs_jax.lanes.lane_solve` (diffrax solvers),
    :func:`lbcs_jax.crossing_lanes.lane_solve` (crossing solvers, ``lateral="full"``), or ``None`` (the
    mirror model, whose balls are not in lanes: vmapped groups)."""
    if settings.solver not in CROSSING_SOLVERS:
        return lane_solve
    return crossing_lane_solve if settings.lateral == "full" else None


def _in_groups(batched, x0s, params_batch, size: int, n_valid=None):
    """``batched(x0s, params_batch)`` run on consecutive groups of ``size`` samples, one group after the
    other (``lax.map``); groups that start at or after ``n_valid`` (padding) are not integrated."""
    n = x0s.shape[0]
    g = -(-n // size)
    idx = jnp.minimum(jnp.arange(g * size), n - 1)  # the last group is padded with the last sample
    grouped = jax.tree_util.tree_map(lambda a: a[idx].reshape((g, size) + a.shape[1:]), (x0s, params_batch))
    shape = jax.eval_shape(batched, *jax.tree_util.tree_map(lambda a: a[0], grouped))
    skip = lambda *_: jax.tree_util.tree_map(lambda sd: jnp.zeros(sd.shape, sd.dtype), shape)  # noqa: E731

    def group(args):
        k, (xs, ps) = args
        if n_valid is None:
            return batched(xs, ps)
        return jax.lax.cond(k * size < n_valid, batched, skip, xs, ps)

    rows = jax.lax.map(group, (jnp.arange(g), grouped))
    return jax.tree_util.tree_map(lambda a: a.reshape((g * size,) + a.shape[2:])[:n], rows)


_STATIC = ("settings", "verify", "lanes")
_sweep_rows_jit = jax.jit(sweep_rows, static_argnames=_STATIC)
_sweep_rows_widest_jit = jax.jit(sweep_rows_widest, static_argnames=_STATIC)
_sweep_rows_rest_jit = jax.jit(sweep_rows_rest, static_argnames=_STATIC)
_sweep_rows_from_jit = jax.jit(sweep_rows_from, static_argnames=_STATIC)


def broadcast_params(params: Params, n: int) -> Params:
    """Give every leaf of an unbatched ``params`` a leading axis of length ``n``."""
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), params)


def _is_batched(params: Params, n: int) -> bool:
    return jnp.ndim(params.gains.eps) == 1 and jnp.shape(params.gains.eps)[0] == n


def _take(tree, idx):
    return jax.tree_util.tree_map(lambda a: a[idx], tree)


def _device_sharding(chunk_size: int):
    devs = jax.local_devices()
    if len(devs) < 2 or chunk_size % len(devs):
        return None
    mesh = jax.sharding.Mesh(np.asarray(devs), ("batch",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))


def sweep(
    x0s,
    params: Params,
    t1: float,
    *,
    settings: Settings | None = None,
    verify: bool | Settings = False,
    chunk_size: int | None = None,
    lanes: int | None = 16,
    out_dir=None,
    progress: bool = True,
    max_chunks: int | None = None,
    workers: int | None = None,
    timing: dict | None = None,
) -> SweepResult:
    """Simulate every sample and return one :class:`SweepResult` row each (numpy arrays).

    Args:
        x0s: initial states (n, 12) inside D(L).
        params: :class:`~lbcs_jax.Params`, either unbatched (shared) or with a leading
            axis n on every leaf (per-sample gains, limits, targets).
        t1: horizon, s.
        settings: :class:`~lbcs_jax.Settings` (default ``Settings()``).
        verify: ``True`` or a :class:`~lbcs_jax.Settings` to verify every sample with a
            second integration (twice the cost); unconfirmed answers become ``unresolved``.
        chunk_size: samples per compiled call (and per file with ``out_dir``); the last chunk is
            padded to this size so one compilation serves all (padding is not integrated with
            ``lanes``). Memory per chunk grows as chunk_size × n_save × 12 × 8 bytes. Default:
            the folder's own when ``out_dir`` holds a sweep, else :func:`default_chunk_size` (at
            most 256, a multiple of ``lanes``, as many chunks for each worker: a small sweep uses
            every core).
        lanes: integrations at once inside a chunk (:func:`lane_engine`: diffrax solvers in
            :func:`~lbcs_jax.lanes.lane_solve`, crossing solvers in
            :func:`~lbcs_jax.crossing_lanes.lane_solve`): a lane whose sample is done takes the next
            sample of its chunk, so no lane idles until the chunk's last samples; for diffrax
            solvers it pays when ``chunk_size`` is several times ``lanes``, for the crossing
            solver's relay workload chunks as wide as their lanes measured best
            (docs/performance.md). ``None``: the chunk is one vmapped
            :func:`~lbcs_jax.simulate_batchable`, every sample stepping until the chunk's slowest
            is done; with several local devices (GPUs, or CPU devices forced by
            ``XLA_FLAGS=--xla_force_host_platform_device_count=K``) each chunk is then sharded
            over them when ``chunk_size`` is divisible by their number. Otherwise chunks go to
            the devices in turn.
        out_dir: if given, each chunk is written atomically to ``out_dir/chunks/chunk_XXXXX.npz`` as
            it finishes, with the fingerprint of the sweep's inputs and its row range, and chunks
            already there are loaded instead of recomputed (resume). A chunk that cannot be read or
            belongs to other inputs is named in a :class:`~lbcs_jax.store.StoredFileWarning` and
            recomputed. The inputs are checked against ``out_dir/chunks/inputs.npz``, and the folder
            is claimed for this run (:class:`~lbcs_jax.store.FolderLock`).
        progress: show a tqdm progress bar with samples/s.
        max_chunks: stop after computing this many new chunks (to test interruption);
            then the returned rows cover only the chunks before the first one left out.
        workers: chunks computed at once in threads (default :func:`default_workers`:
            one per CPU core on a CPU backend, one per device on an accelerator). The rows do not
            depend on it.
        timing: if a dict, filled with ``n_loaded``, ``n_computed`` (samples), ``load_s`` and
            ``compute_s`` (wall seconds spent loading stored chunks and computing new ones).

    Returns:
        :class:`SweepResult` with n rows (fewer if ``max_chunks`` stopped early).

    Raises:
        ValueError: invalid params or initial states, mismatched batch sizes, an ``out_dir``
            holding a different sweep, or one in use by another run.
    """
    settings = settings or Settings()
    x0s, pb, vs, chunk_size, lanes, workers = _validated(x0s, params, t1, settings, verify, chunk_size, lanes, workers)
    if chunk_size is None:
        chunk_size = _default_chunk(len(x0s), lanes, workers, out_dir)
    job = _Job(x0s, pb, float(t1), settings, vs, chunk_size, lanes)
    timing = {} if timing is None else timing
    if out_dir is None:
        return _sweep_in(job, None, progress, max_chunks, workers, timing)
    chunk_dir = Path(out_dir) / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    with FolderLock(chunk_dir):
        return _sweep_in(job, chunk_dir, progress, max_chunks, workers, timing)


def _validated(x0s, params, t1, settings, verify, chunk_size, lanes, workers):
    """Checked and normalised inputs of :func:`sweep` (raises ``ValueError`` naming the bad one)."""
    x0s = validate_state(x0s, params, name="x0s")
    x0s = np.asarray(x0s)
    if x0s.ndim != 2:
        raise ValueError(f"x0s must have shape (n, 12), got {x0s.shape}")
    n = x0s.shape[0]
    if n == 0:
        raise ValueError("x0s is empty: nothing to sweep")
    validate_params(params)
    pb = params if _is_batched(params, n) else broadcast_params(params, n)
    if np.shape(pb.gains.eps) != (n,):
        raise ValueError(f"params batch has {np.shape(pb.gains.eps)} samples, x0s has {n}")
    if not isinstance(settings, Settings):  # a Settings has checked itself
        raise ValueError(f"settings must be an lbcs_jax.Settings, got {type(settings).__name__}")
    if not (verify is None or isinstance(verify, bool | Settings)):
        raise ValueError(f"verify must be True, False or an lbcs_jax.Settings, got {type(verify).__name__}")
    vs = verification_partner(settings) if verify is True else (verify or None)
    for name, v in (("chunk_size", 1 if chunk_size is None else chunk_size), ("lanes", 1 if lanes is None else lanes)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    if not float(t1) > 0 or not math.isfinite(float(t1)):
        raise ValueError(f"t1 must be > 0 and finite (the sweep starts at t = 0), got {t1}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    # numpy ints: JSON, static
    return x0s, pb, vs, None if chunk_size is None else int(chunk_size), None if lanes is None else int(lanes), workers


class _Job(NamedTuple):
    x0s: np.ndarray
    pb: Params
    t1: float
    settings: Settings
    vs: Settings | None
    chunk_size: int
    lanes: int | None

    @property
    def n(self) -> int:
        return self.x0s.shape[0]

    def rows(self, c: int) -> tuple[int, int]:
        return c * self.chunk_size, min((c + 1) * self.chunk_size, self.n)


def _sweep_in(job: _Job, chunk_dir, progress, max_chunks, workers, timing) -> SweepResult:
    """The body of :func:`sweep` once its inputs are valid (and its folder claimed)."""
    n, chunk_size = job.n, job.chunk_size
    n_chunks = math.ceil(n / chunk_size)
    fp = _open_inputs(chunk_dir, job) if chunk_dir is not None else None
    sharding = _device_sharding(chunk_size) if job.lanes is None else None
    workers = default_workers(sharding) if workers is None else workers
    t_load = time.perf_counter()
    rows: dict[int, SweepResult] = {}
    todo = []
    for c in range(n_chunks):
        loaded = _load_chunk(chunk_dir, c, job, fp) if chunk_dir is not None else None
        if loaded is not None:
            rows[c] = loaded
        elif max_chunks is not None and len(todo) >= max_chunks:
            break  # rows then cover only the chunks before this one
        else:
            todo.append(c)
    covered = len(rows) + len(todo)  # chunks 0 .. covered − 1, loaded or to compute
    timing.update(n_loaded=sum(len(r.outcome) for r in rows.values()), load_s=time.perf_counter() - t_load)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=min(n, covered * chunk_size), unit="sample", desc="sweep", smoothing=0.1)
        bar.update(timing["n_loaded"])
    t_start = time.perf_counter()
    try:
        _compute_chunks(job, todo, chunk_dir, fp, sharding, workers, rows, bar)
    finally:
        if bar is not None:
            bar.close()
        timing.update(n_computed=sum(len(rows[c].outcome) for c in todo if c in rows))
        timing.update(compute_s=time.perf_counter() - t_start)
    if not rows:
        return SweepResult(*(np.zeros((0,)) for _ in SweepResult._fields))
    ordered = [rows[c] for c in sorted(rows)]
    return SweepResult(*(np.concatenate([getattr(r, f) for r in ordered]) for f in SweepResult._fields))


def _compute_chunks(job: _Job, todo, chunk_dir, fp, sharding, workers, rows, bar) -> None:
    """Compute the chunks ``todo`` into ``rows`` (and ``chunk_dir``), ``workers`` at a time."""
    devices = jax.local_devices()
    compiled, compile_lock = {}, threading.Lock()
    t1 = job.t1

    later = narrows_later(job.settings, job.vs, job.lanes, job.chunk_size)
    static = dict(settings=job.settings, verify=job.vs, lanes=job.lanes)

    def call(fn, key, dyn, kw):
        # Compiled ahead of time, once per device, under a lock: concurrent first calls of a jit
        # function would each compile it; this way the other workers wait for the one compilation.
        if (fn, key) not in compiled:  # checked again under the lock: only the first caller compiles
            with compile_lock:
                if (fn, key) not in compiled:
                    compiled[fn, key] = fn.lower(*dyn, **static, **kw).compile()
        return compiled[fn, key](*dyn, **kw)

    def run_chunk(c, xc, pc, n_valid):
        dyn = (xc, pc, jnp.asarray(t1, jnp.float64))
        kw = {} if job.lanes is None else {"n_valid": jnp.asarray(n_valid, jnp.int32)}
        key = c % len(devices) if sharding is None else 0
        if not later:
            return call(_sweep_rows_jit, key, dyn, kw)
        # The narrower widths of crossing lanes compile only when a straggler is left (≈ 40 % of the
        # chunk's compile time at the ROA study's 20 000-step line, where none is); labels compile once
        carry, going = call(_sweep_rows_widest_jit, key, dyn, kw)
        if bool(going):
            carry = call(_sweep_rows_rest_jit, key, dyn, dict(kw, carry=carry))
        return call(_sweep_rows_from_jit, key, dyn, dict(kw, carry=carry))

    def compute(c):
        lo, hi = job.rows(c)
        idx = np.minimum(np.arange(lo, lo + job.chunk_size), job.n - 1)  # pad with the last sample
        xc, pc = jnp.asarray(job.x0s[idx]), _take(job.pb, idx)
        if sharding is not None:
            xc, pc = jax.device_put((xc, pc), sharding)
        elif len(devices) > 1:
            xc, pc = jax.device_put((xc, pc), devices[c % len(devices)])
        res = run_chunk(c, xc, pc, hi - lo)
        res = SweepResult(*(np.asarray(a)[: hi - lo] for a in res))
        if chunk_dir is not None:
            # atomic, with the sweep's fingerprint and its own rows: a chunk file cannot be mistaken
            atomic_savez(_chunk_path(chunk_dir, c), fingerprint=fp, rows=np.asarray([lo, hi]), **res._asdict())
        return c, res

    t_start, done = time.perf_counter(), 0

    def finished(c, res):
        nonlocal done
        rows[c] = res
        done += len(res.outcome)
        if bar is not None:
            bar.update(len(res.outcome))
            bar.set_postfix(samples_per_s=f"{done / (time.perf_counter() - t_start):.1f}")

    if workers == 1 or len(todo) < 2:
        for c in todo:
            finished(*compute(c))
        return
    # Chunks run concurrently: JAX releases the GIL while a compiled call runs, and one chunk keeps
    # about one core busy (docs/performance.md). Results do not depend on the number of workers.
    from concurrent.futures import ThreadPoolExecutor, as_completed

    ex = ThreadPoolExecutor(workers)
    try:
        for fut in as_completed([ex.submit(compute, c) for c in todo]):
            finished(*fut.result())
    except BaseException:
        # An error or Ctrl-C: drop the queued chunks instead of waiting for them (the ones running
        # finish and are written; a rerun resumes from there).
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown()


def default_chunk_size(n: int, workers: int, *, multiple: int = 16, most: int = 256) -> int:
    """The chunk size :func:`sweep` uses by default: as many chunks for each worker, each at most
    ``most`` samples, in a multiple of ``multiple`` (the lanes).

    ⌈n / m⌉ with m = workers·⌈n / (most·workers)⌉ chunks, rounded up to a multiple of ``multiple``
    and capped at max(most, multiple). With ``multiple`` = lanes every chunk is at least as wide as
    its lanes, so the lane width, and with it the steps and labels, are those of any machine (values
    reduced from the saved states agree to rounding); and sweeps compile
    at most most/multiple chunk shapes over all n. Measured: ``benchmarks/default_chunks.py``.

    Args:
        n: samples (≥ 1).
        workers: chunks computed at once (≥ 1).
        multiple: the chunk size's granularity (≥ 1; :func:`sweep` passes its ``lanes``, 1 without).
        most: the largest chunk unless ``multiple`` is larger.

    Returns:
        The chunk size (int ≥ 1).
    """
    if n < 1 or workers < 1 or multiple < 1:
        raise ValueError(f"default_chunk_size needs n, workers, multiple >= 1, got {n}, {workers}, {multiple}")
    m = workers * math.ceil(n / (most * workers))
    return min(max(most, multiple), -(-math.ceil(n / m) // multiple) * multiple)


def _default_chunk(n: int, lanes, workers, out_dir) -> int:
    """:func:`sweep`'s chunk size when none is given: a folder's own (so it resumes on any machine),
    else :func:`default_chunk_size` for the workers that will run (without lanes on several
    devices: one chunk, a multiple of the devices, so that it is sharded over them)."""
    stored = _stored_chunk_size(Path(out_dir) / "chunks") if out_dir is not None else None
    if stored is not None:
        return stored
    devices = len(jax.local_devices())
    if lanes is None and devices > 1:  # each chunk is sharded over the devices: one wide chunk that divides
        return default_chunk_size(n, 1, multiple=devices)
    return default_chunk_size(n, default_workers() if workers is None else workers, multiple=lanes or 1)


def _stored_chunk_size(chunk_dir: Path) -> int | None:
    """The chunk size recorded in a sweep folder's inputs.npz (None if there is none or it cannot be
    read: :func:`_open_inputs` then says so, and checks the whole file against the sweep's fingerprint,
    which includes the chunk size). Reads the ``meta`` entry alone: the file also holds every x0 and
    parameter, which :func:`_open_inputs` loads once."""
    try:
        with np.load(chunk_dir / "inputs.npz", allow_pickle=False) as z:
            size = json.loads(str(z["meta"]))["chunk_size"]
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
        return None
    return size if isinstance(size, int) and size >= 1 else None


def default_workers(sharding=None) -> int:
    """Chunks :func:`sweep` runs at once by default: one per CPU core this process may use
    (at most 8) on a CPU backend; one per device on an accelerator; 1 when a chunk is sharded
    over several devices."""
    if sharding is not None:
        return 1
    if jax.default_backend() != "cpu":
        return len(jax.local_devices())
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(8, cores or 1))


def _chunk_path(chunk_dir: Path, c: int) -> Path:
    return chunk_dir / f"chunk_{c:05d}.npz"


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


def _inputs_meta(job: _Job) -> dict:
    inputs = {
        "row_schema": [ROW_SCHEMA, *SweepResult._fields],
        "t1": job.t1,
        "settings": job.settings._asdict(),
        "verify": job.vs and job.vs._asdict(),
        "chunk_size": job.chunk_size,
        "lanes": job.lanes,
    }
    if job.lanes is not None and any(x.solver not in IMPLICIT_SOLVERS for x in (job.settings, job.vs) if x):
        # Rows of explicit solvers in lanes moved by rounding when their step was unrolled.
        inputs["explicit_step"] = "unrolled"
    return inputs


def _open_inputs(chunk_dir: Path, job: _Job) -> str:
    """Fingerprint of the sweep's inputs; refuse a folder that holds a different sweep.

    ``inputs.npz`` records the inputs (for reading and for this check). If it is missing or cannot
    be read it is written anew: every chunk carries the fingerprint itself, so chunks of another
    sweep are still recognised (and recomputed) one by one.
    """
    leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(job.pb)]
    meta = json.dumps(_inputs_meta(job))
    fp = fingerprint(meta, job.x0s, *leaves)
    f = chunk_dir / "inputs.npz"
    try:
        z = load_npz(f, fields=("meta", "x0s"))
    except FileNotFoundError:
        z = None
    except StoredFileError as exc:
        warnings.warn(f"{exc}; writing it anew (the chunks are checked one by one)", StoredFileWarning, stacklevel=3)
        z = None
    if z is not None:
        if "fingerprint" in z:
            same = str(z["fingerprint"]) == fp
        else:  # written before inputs carried a fingerprint: compare the inputs themselves
            same = (
                str(z["meta"]) == meta
                and z["x0s"].shape == job.x0s.shape
                and np.array_equal(z["x0s"], job.x0s)
                and all(f"p{i}" in z and np.array_equal(z[f"p{i}"], a) for i, a in enumerate(leaves))
            )
        if not same:
            hint = "use another output folder (--out, out_dir) or delete it"
            raise ValueError(f"{chunk_dir} holds chunks of a different sweep; {hint}")
        if "fingerprint" in z:
            return fp
    atomic_savez(f, fingerprint=fp, x0s=job.x0s, meta=np.asarray(meta), **{f"p{i}": a for i, a in enumerate(leaves)})
    return fp


def _load_chunk(chunk_dir: Path, c: int, job: _Job, fp: str) -> SweepResult | None:
    """Chunk ``c`` if it is stored, readable and belongs to these inputs and rows; else None
    (a damaged or foreign file is named in a :class:`~lbcs_jax.store.StoredFileWarning`)."""
    path = _chunk_path(chunk_dir, c)
    if not path.exists():
        return None
    lo, hi = job.rows(c)
    try:
        z = load_npz(path, fields=(*SweepResult._fields, "rows"), fingerprint_value=fp)
        if z["rows"].tolist() != [lo, hi] or any(len(z[f]) != hi - lo for f in SweepResult._fields):
            raise StoredFileError(f"{path} holds rows {z['rows'].tolist()}, not chunk {c}'s [{lo}, {hi})")
    except StoredFileError as exc:
        warnings.warn(f"{exc}; recomputing chunk {c}", StoredFileWarning, stacklevel=4)
        return None
    return SweepResult(*(z[f] for f in SweepResult._fields))


# ---- samplers -------------------------------------------------------------------------------


def _coord_index(coords) -> list[int]:
    idx = []
    for c in coords:
        if c not in STATE_NAMES:
            raise ValueError(f"unknown state coordinate {c!r}; valid: {STATE_NAMES}")
        idx.append(STATE_NAMES.index(c))
    return idx


def place(base_state, coords, values, params: Params | None = None, *, relative_to_target: bool = True):
    """States (n, 12): ``base_state`` with ``coords`` set to ``values`` (n, k).

    Position coordinates (x, y, z) are offsets from the target when ``relative_to_target``.
    """
    idx = _coord_index(coords)
    values = np.asarray(values, float).reshape(-1, len(idx))
    out = np.tile(np.asarray(base_state, float), (values.shape[0], 1))
    for j, i in enumerate(idx):
        shift = float(params.target.tau[i]) if (relative_to_target and i < 3 and params is not None) else 0.0
        out[:, i] = shift + values[:, j]
    return out


def _check_count(n) -> None:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be a positive integer (number of samples), got {n!r}")


def sample_box(key, n: int, low, high, *, kind: str = "uniform") -> np.ndarray:
    """n points (n, k) in the box [low, high]: ``uniform``, ``lhs`` (Latin hypercube) or ``gaussian``
    (mean (low + high)/2, standard deviation (high − low)/4, i.e. the box is ±2σ). Seeded by ``key``."""
    _check_count(n)
    low, high = np.asarray(low, float), np.asarray(high, float)
    if low.shape != high.shape or low.ndim != 1:
        raise ValueError("low and high must be 1-D of equal length")
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"sampler box must be finite, got low={low.tolist()}, high={high.tolist()}")
    if np.any(high <= low):
        raise ValueError(f"empty sampler box: need high > low, got low={low.tolist()}, high={high.tolist()}")
    k = low.size
    if kind == "uniform":
        u = np.asarray(jax.random.uniform(key, (n, k)))
    elif kind == "lhs":
        k1, k2 = jax.random.split(key)
        perms = np.stack([np.asarray(jax.random.permutation(kk, n)) for kk in jax.random.split(k1, k)], axis=1)
        u = (perms + np.asarray(jax.random.uniform(k2, (n, k)))) / n
    elif kind == "gaussian":
        z = np.asarray(jax.random.normal(key, (n, k)))
        return (low + high) / 2 + z * (high - low) / 4
    else:
        raise ValueError(f"sampler kind must be uniform, lhs or gaussian, got {kind!r}")
    return low + u * (high - low)


def grid_2d(low, high, num) -> np.ndarray:
    """Regular grid over two coordinates: (num[0]·num[1], 2), row-major in the second coordinate."""
    a = np.linspace(low[0], high[0], num[0])
    b = np.linspace(low[1], high[1], num[1])
    A, B = np.meshgrid(a, b, indexing="ij")
    return np.stack([A.ravel(), B.ravel()], axis=1)


def sample_log_uniform(key, n: int, low: float, high: float) -> np.ndarray:
    """n values log-uniform in [low, high] (for gains spanning decades)."""
    _check_count(n)
    if not (0 < low < high < math.inf):
        raise ValueError(f"log-uniform needs 0 < low < high < inf, got {low}, {high}")
    u = np.asarray(jax.random.uniform(key, (n,)))
    return np.exp(np.log(low) + u * (np.log(high) - np.log(low)))


def set_param_column(pb: Params, field: str, values) -> Params:
    """Per-sample values for one parameter entry, ``field`` like ``"gains.delta[2]"`` or ``"gains.eps"``."""
    name, _, idx = field.partition("[")
    group, _, leaf = name.partition(".")
    sub = getattr(pb, group, None)
    if sub is None or leaf not in sub._fields:
        raise ValueError(f"unknown parameter {field!r}")
    arr = jnp.asarray(getattr(sub, leaf))
    values = jnp.asarray(values, jnp.float64)
    if idx:
        i = int(idx.rstrip("]"))
        if arr.ndim != 2 or not 0 <= i < arr.shape[1]:
            raise ValueError(f"index out of range in {field!r}")
        arr = arr.at[:, i].set(values)
    else:
        arr = jnp.broadcast_to(values, arr.shape)
    return pb._replace(**{group: sub._replace(**{leaf: arr})})


# ---- ROA along rays ---------------------------------------------------------------------------


def roa_radius(
    base_state,
    params: Params,
    coords,
    directions,
    r_max: float,
    t1: float,
    *,
    settings: Settings | None = None,
    n_bisect: int = 8,
    progress: bool = False,
):
    """ROA boundary along rays by vmapped bisection on the ray radius.

    For each unit direction d (in the space of ``coords``, positions as offsets from the
    target) find the radius where samples ``base + r·d`` stop being attracted, assuming the
    ROA is star-shaped along the ray. All rays are simulated together in each bisection step;
    ``progress=True`` shows one bar over the steps.

    Returns:
        dict with ``low`` (largest radius found attracted), ``high`` (smallest found not
        attracted; ``inf`` if r_max itself was attracted), ``width`` (high − low) and
        ``n_unresolved`` per ray (evaluations whose label was neither converged nor
        not_converged; they are treated as "not attracted" for the bisection and counted).
    """
    settings = settings or Settings()
    d = np.asarray(directions, float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    m = d.shape[0]
    lo, hi = np.zeros(m), np.full(m, float(r_max))
    unresolved = np.zeros(m, int)

    def attracted(r):
        x0 = place(base_state, coords, d * r[:, None], params)
        res = sweep(x0, params, t1, settings=settings, chunk_size=m, progress=False)
        o = np.asarray(res.outcome)
        return o == CONVERGED, ~np.isin(o, RESOLVED)

    bar = None
    if progress:  # one bar over the bisection steps (each a sweep of the m rays, without its own bar)
        from tqdm.auto import tqdm

        bar = tqdm(total=n_bisect + 1, unit="step", desc="roa_radius")
    ok_max, un = attracted(hi)
    unresolved += un
    hi = np.where(ok_max, np.inf, hi)
    lo = np.where(ok_max, float(r_max), lo)
    for _ in range(n_bisect):
        if bar is not None:
            bar.update(1)
        active = np.isfinite(hi)
        if not active.any():
            break
        mid = np.where(active, 0.5 * (lo + np.where(active, hi, lo)), lo)
        ok, un = attracted(np.maximum(mid, 1e-12))
        unresolved += un & active
        lo = np.where(active & ok, mid, lo)
        hi = np.where(active & ~ok, mid, hi)
    if bar is not None:
        bar.close()
    return {"directions": d, "low": lo, "high": hi, "width": hi - lo, "n_unresolved": unresolved}
