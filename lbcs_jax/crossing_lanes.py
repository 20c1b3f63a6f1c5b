"""Persistent lanes for the crossing solver: :func:`lbcs_jax.crossing.solve` on many samples at once,
each lane saving on its own and refilled with the next sample when its own is done.

Why: a ``vmap`` of :func:`~lbcs_jax.crossing.solve` runs its inner loop until *every* lane has
passed its next save time, so a group pays, per save interval, its slowest lane's steps; a sample in
the relay of the Table 1 ROA config spends nearly all its steps in the short time around each pass
through the target, and the passes of different samples fall in different intervals.
Here the inner loop stops as soon as *any* active lane has passed its next save time (or stopped);
that lane saves, a lane whose sample is done writes its row and takes the next sample, and every
other lane goes on where it was. Each lane takes the steps its sample takes alone, up to the rounding
of vectorised arithmetic (the same counts on short runs, tested; in the relay, where rounding decides
the phase, step counts drift apart by a few percent over a minute); a vectorised step of many lanes
costs less per lane than one lane alone (docs/performance.md).

The tail: once no sample is left to start, the lanes still running pay the whole width's step; the
last sample running goes on in one lane (:func:`widths`), its state carried over unchanged. The
widths can run in two calls (:func:`lane_solve_widest`, then :func:`lane_solve_rest` from its
:class:`LaneCarry`, labelled by :func:`lane_trajectories`; bitwise :func:`lane_solve`);
:func:`lbcs_jax.sweep.sweep` compiles the rest only for a chunk that leaves a sample running (a
large part of a chunk's lowering and compile time otherwise: docs/performance.md).

Without the mirror model only (``lateral="full"``); :func:`lbcs_jax.sweep.sweep_rows` runs
``lateral="mirror"`` in vmapped groups as before. Forward only: not for differentiation.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import crossing
from .formulation import FORMULATIONS
from .integrators import CrossingIntegrator, crossing_results, integrator_of
from .lanes import idle_beyond, refill
from .params import Params
from .trajectory import label_solution


class _Ops(NamedTuple):
    start: object  # start(j) -> a fresh _Lane on sample j
    step: object  # step(c, i, p) -> c: one attempted step of crossing.solve's inner loop
    save: object  # save(before, z, h_use, i, ys_saved, ts_saved) -> (i, ys_saved, ts_saved)


class _Lane(NamedTuple):
    z: jax.Array  # (28,) the packed floats of crossing.solve (t, tc, k, h, y, f)
    tally: jax.Array  # (4,) accepted, rejected, code, crossed
    i: jax.Array  # the next save index
    ts_saved: jax.Array  # (n_save,) inf where not reached
    ys_saved: jax.Array  # (n_save, 12)
    sample: jax.Array  # the sample integrated; idle lanes: the scratch row n
    params: Params


def widths(lanes: int) -> tuple:
    """The lane counts the run steps at, widest first: ``(lanes, 1)``, or ``(lanes,)`` below 4 lanes.

    Each width compiles the step once more, and narrowing pays only for a tail that one lane runs far
    faster than the full width: a straggler costs several times more at 8 lanes than alone, but little
    more at 2 (docs/performance.md). Middle widths would cost a compile each; chunks as wide as their
    lanes measured best on the ROA config (benchmarks/roa_lanes.py).
    """
    lanes = max(1, int(lanes))
    return (lanes, 1) if lanes >= 4 else (lanes,)


def _lane_ops(x0s, params_batch: Params, ts, form, *, tableau, rtol, atol, g_ref, h0) -> _Ops:
    """The per-lane operations (vmap them): ``start``, ``step`` and ``save`` of :class:`_Ops`."""
    n = x0s.shape[0]

    def start(j):
        p = jax.tree_util.tree_map(lambda a: a[jnp.clip(j, 0, n - 1)], params_batch)
        y0 = form.to_internal(x0s[jnp.clip(j, 0, n - 1)], p)
        z0, ys, tsv = crossing.start_run(y0, crossing.sundman_field(p, form, g_ref), ts, h0)
        return _Lane(z0, jnp.zeros(4, int), jnp.asarray(1), tsv, ys, jnp.asarray(j), p)

    def step(c, i, p):
        z, tally, before, h_use = c
        stepper = crossing.stepper(crossing.sundman_field(p, form, g_ref), p, form, ts, tableau, rtol, atol, None)
        return stepper((z, tally, before, h_use, ()), i)[:4]

    def save(before, z, h_use, i, ys_saved, ts_saved):
        return crossing.save_from(ts, before, z, h_use, i, ys_saved, ts_saved)

    return _Ops(start, step, save)


def _finish(lane: _Lane, done, out: dict, ts, idle: int) -> dict:
    """Write the rows of the ``done`` lanes into ``out`` (``ts`` (n+1, n_save), ``ys`` (n+1, n_save, 12),
    ``t_end`` (n+1,), ``y_end`` (n+1, 12), ``code`` (n+1,), ``stats`` (n+1, 3); row n is the scratch
    row of the lanes not done) as :func:`crossing.solve` returns them; returns ``out``."""
    acc, rej = lane.tally[:, 0], lane.tally[:, 1]
    end = jax.vmap(crossing.end_of_run, (None, 0, 0, 0, 0, 0))
    t_end, y_end, code = end(ts, lane.i, lane.tally[:, 2], lane.z[:, 0], lane.z[:, crossing.Y_PART], lane.ys_saved)
    row = jnp.where(done, lane.sample, idle)
    return dict(
        out,
        ts=out["ts"].at[row].set(lane.ts_saved),
        ys=out["ys"].at[row].set(lane.ys_saved),
        t_end=out["t_end"].at[row].set(t_end),
        y_end=out["y_end"].at[row].set(y_end),
        code=out["code"].at[row].set(code),
        stats=out["stats"].at[row].set(jnp.stack([acc + rej, acc, rej], -1)),
    )


def _run(lane: _Lane, ptr, out: dict, ops: _Ops, ts, *, n_valid, max_steps, idle: int, stop_at):
    """Step the lanes (one width; every leaf of ``lane`` has a leading lane axis) until every sample is
    done, or — ``stop_at`` not None — until no sample is left to start and at most ``stop_at`` lanes
    are active. ``ptr``: the next sample to start; ``out``: the rows (:func:`_finish`). Returns
    ``(lane, ptr, out)``."""
    start_v, step_v, save_v = jax.vmap(ops.start), jax.vmap(ops.step), jax.vmap(ops.save)
    n_save = ts.shape[0]

    def going(tally, active):
        return jnp.all((crossing.running(tally, max_steps) & (tally[:, 3] == 0)) | ~active)

    def body(c):
        lane, ptr, out = c
        active = lane.sample < n_valid
        # every active lane is running here, so each inner step counts for all of them; it stops at the
        # first lane that passes its save time (or stops), before that lane could step again
        inner0 = (lane.z, lane.tally, lane.z, lane.z[:, 3])
        z, tally, before, h_use = jax.lax.while_loop(
            lambda s: going(s[1], active), lambda s: step_v(s, lane.i, lane.params), inner0
        )
        crossed = tally[:, 3] != 0
        i, ys, tsv = jax.lax.cond(
            jnp.any(crossed & active),
            lambda: save_v(before, z, h_use, lane.i, lane.ys_saved, lane.ts_saved),
            lambda: (lane.i, lane.ys_saved, lane.ts_saved),
        )
        lane = lane._replace(z=z, tally=tally.at[:, 3].set(0), i=i, ys_saved=ys, ts_saved=tsv)
        done = active & ~((i < n_save) & crossing.running(tally, max_steps))

        def finish(a):
            lane, ptr, out = a
            out = _finish(lane, done, out, ts, idle)
            return (*refill(lane, ptr, done, start_v, n_valid, idle), out)

        return jax.lax.cond(jnp.any(done), finish, lambda a: a, (lane, ptr, out))

    def cond(c):
        lane, ptr, _ = c
        active = lane.sample < n_valid
        more = jnp.any(active)
        if stop_at is None:
            return more
        return more & ((ptr < n_valid) | (jnp.sum(active) > stop_at))

    return jax.lax.while_loop(cond, body, (lane, ptr, out))


def _narrow(lane: _Lane, width: int, n_valid, idle: int) -> _Lane:
    """The active lanes (at most ``width``) moved, unchanged, into ``width`` lanes; the rest idle."""
    active = lane.sample < n_valid
    order = jnp.argsort(~active, stable=True)[:width]
    return idle_beyond(jax.tree_util.tree_map(lambda a: a[order], lane), n_valid, idle)


class LaneCarry(NamedTuple):
    """Where :func:`solve_lanes` stands between its widths: the lanes, the next sample to start and
    the rows written so far (:func:`_finish`); a pytree, so it passes from one jit call to the next."""

    lane: _Lane
    ptr: jax.Array
    out: dict


def _setup(x0s, params_batch: Params, form, ts, *, rtol, atol, max_steps, tableau, n_valid, g_ref):
    """The checked inputs' ``(ops, n_valid)`` for :func:`solve_lanes` and its phases."""
    n = x0s.shape[0]
    if n < 1 or ts.shape[0] < 2 or max_steps < 1:
        raise ValueError(f"solve_lanes needs samples, two save times and a step: n={n}, n_save={ts.shape[0]}")
    n_valid = n if n_valid is None else jnp.clip(n_valid, 0, n)
    g_ref = crossing.DEFAULT_G_REF if g_ref is None else g_ref
    ops = _lane_ops(
        x0s, params_batch, ts, form, tableau=tableau, rtol=rtol, atol=atol, g_ref=g_ref, h0=crossing.DEFAULT_H0
    )
    return ops, n_valid


def _first_carry(ops: _Ops, x0s, ts, width: int, n_valid) -> LaneCarry:
    """The first ``width`` samples started (those ≥ ``n_valid`` idle) and every row still empty."""
    n, n_save = x0s.shape[0], ts.shape[0]
    out = {
        "ts": jnp.full((n + 1, n_save), jnp.inf, ts.dtype),
        "ys": jnp.full((n + 1, n_save, 12), jnp.inf, x0s.dtype),
        "t_end": jnp.full(n + 1, jnp.nan, ts.dtype),
        "y_end": jnp.zeros((n + 1, 12), x0s.dtype),
        "code": jnp.ones(n + 1, int),
        "stats": jnp.zeros((n + 1, 3), int),  # the dtype of crossing.solve's tally
    }
    lane = idle_beyond(jax.vmap(ops.start)(jnp.arange(width)), n_valid, n)
    return LaneCarry(lane, jnp.asarray(width), out)


def _advance(carry: LaneCarry, ops: _Ops, ts, ws: tuple, ks, *, n_valid, max_steps) -> LaneCarry:
    """Run the widths ``ws[k]`` for k in ``ks``: each (after the first of the run) starts with the
    active lanes narrowed into it and stops where the next width takes over."""
    idle = carry.out["t_end"].shape[0] - 1
    lane, ptr, out = carry
    for k in ks:
        if k:
            lane = _narrow(lane, ws[k], n_valid, idle)
        nxt = ws[k + 1] if k + 1 < len(ws) else None
        lane, ptr, out = _run(lane, ptr, out, ops, ts, n_valid=n_valid, max_steps=max_steps, idle=idle, stop_at=nxt)
    return LaneCarry(lane, ptr, out)


def lane_outputs(carry: LaneCarry):
    """:func:`solve_lanes`' return value from the rows of ``carry`` (the scratch row dropped); rows of
    samples still running (:func:`pending`) are not written yet."""
    out = {key: v[:-1] for key, v in carry.out.items()}
    st = out["stats"]
    return out["ts"], out["ys"], out["t_end"], out["y_end"], out["code"], (st[:, 0], st[:, 1], st[:, 2])


def pending(carry: LaneCarry, n_valid=None):
    """Whether a sample of ``carry`` is still running: its rows are then not all written.

    Args:
        carry: a :class:`LaneCarry` of :func:`lane_solve_widest`.
        n_valid: the ``n_valid`` it was made with (default: every sample).

    Returns:
        A bool array (scalar).
    """
    n = carry.out["t_end"].shape[0] - 1
    n_valid = n if n_valid is None else jnp.clip(n_valid, 0, n)
    return jnp.any(carry.lane.sample < n_valid)


def solve_lanes(
    x0s, params_batch: Params, form, ts, *, rtol, atol, max_steps, tableau, lanes: int = 16, n_valid=None, g_ref=None
):
    """:func:`crossing.solve` (no mirror model) for every sample, ``lanes`` at a time (pure, jit-able).

    Args:
        x0s: initial states (n, 12), natural coordinates.
        params_batch: :class:`~lbcs_jax.Params` with a leading axis n on every leaf.
        form: a :class:`~lbcs_jax.formulation.Formulation`; ts: save times (n_save,), s.
        rtol, atol, max_steps, tableau: as :func:`crossing.solve`'s.
        lanes: integrations at once (static); at most n are used.
        n_valid: integrate only the first ``n_valid`` samples (may be traced; default n); the rows
            after it keep ``t_end`` NaN.
        g_ref: the Sundman clock's reference G, m² (default :data:`crossing.DEFAULT_G_REF`).

    Returns:
        ``(ts_saved, ys_saved, t_end, y_end, code, (steps, accepted, rejected))`` with a leading axis
        n, each row what :func:`crossing.solve` returns for that sample alone.
    """
    kw = dict(rtol=rtol, atol=atol, max_steps=max_steps, tableau=tableau, lanes=lanes, n_valid=n_valid, g_ref=g_ref)
    return lane_outputs(_solve(x0s, params_batch, form, ts, phase="all", carry=None, **kw))


def _solve(
    x0s, params_batch, form, ts, *, phase, carry, rtol, atol, max_steps, tableau, lanes=16, n_valid=None, g_ref=None
) -> LaneCarry:
    """The widths of ``phase`` ("all", "widest", "rest": from ``carry``); returns the carry after them."""
    ops, n_valid = _setup(
        x0s,
        params_batch,
        form,
        ts,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        tableau=tableau,
        n_valid=n_valid,
        g_ref=g_ref,
    )
    ws = widths(min(int(lanes), x0s.shape[0]))
    if carry is None:
        carry = _first_carry(ops, x0s, ts, ws[0], n_valid)
    elif (carry.out["t_end"].shape[0], carry.lane.sample.shape[0]) != (x0s.shape[0] + 1, ws[0]):
        raise ValueError(
            f"a carry of {carry.out['t_end'].shape[0] - 1} samples in {carry.lane.sample.shape[0]} lanes "
            f"does not belong to {x0s.shape[0]} samples in {ws[0]} lanes"
        )
    ks = {"all": range(len(ws)), "widest": range(1), "rest": range(1, len(ws))}[phase]
    return _advance(carry, ops, ts, ws, ks, n_valid=n_valid, max_steps=max_steps)


def _checked(settings):
    """``settings``' formulation, if they are a crossing solver's with ``lateral="full"``."""
    s = settings
    if not isinstance(integrator_of(s), CrossingIntegrator) or s.lateral != "full":
        raise ValueError(f"crossing lanes need a crossing solver with lateral='full', got {s.solver!r}, {s.lateral!r}")
    return FORMULATIONS[s.formulation]


def _save_times(t1, settings):
    """The save grid (n_save,) from 0 to ``t1``, s."""
    return jnp.linspace(jnp.zeros((), jnp.float64), jnp.asarray(t1, jnp.float64), settings.n_save)


def lane_solve(x0s, params_batch: Params, t1, settings, *, lanes: int = 16, n_valid=None):
    """Labelled trajectories of a crossing solver (``lateral="full"``), ``lanes`` at a time
    (pure, jit-able): what ``jax.vmap(simulate_batchable)`` gives, row by row, to rounding.

    Args:
        x0s: initial states (n, 12), natural coordinates, inside D(L).
        params_batch: :class:`~lbcs_jax.Params` with a leading axis n on every leaf.
        t1: horizon, s (scalar > 0; may be traced).
        settings: :class:`~lbcs_jax.Settings` (static) with a crossing solver and ``lateral="full"``.
        lanes, n_valid: as :func:`solve_lanes`'.

    Returns:
        :class:`~lbcs_jax.Trajectory` with a leading axis n (``parted_at``, ``verify_max_diff`` NaN;
        padding rows labelled ``nonfinite``).
    """
    carry = _lane_phase(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid, phase="all", carry=None)
    return lane_trajectories(params_batch, t1, settings, carry)


def lane_solve_widest(x0s, params_batch: Params, t1, settings, *, lanes: int = 16, n_valid=None) -> LaneCarry:
    """:func:`lane_solve` at its widest width only, up to where the next would take over (pure, jit-able).

    Why: a caller that runs this in one jit call compiles the narrower widths only if a sample is
    still running (:func:`lbcs_jax.sweep.sweep` does). The widest width stops once no sample is left to
    start and at most one runs: :func:`pending` unless the last lanes stop in the same step (at a step
    cap that all reach together), or there is one width (fewer than 4 lanes) and this is the whole run.

    Returns:
        The :class:`LaneCarry`: unless :func:`pending` (carry, n_valid), :func:`lane_trajectories` of
        it are :func:`lane_solve`'s; else of :func:`lane_solve_rest`'s carry, bitwise.
    """
    return _lane_phase(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid, phase="widest", carry=None)


def lane_solve_rest(
    x0s, params_batch: Params, t1, settings, *, carry: LaneCarry, lanes: int = 16, n_valid=None
) -> LaneCarry:
    """The narrower widths from :func:`lane_solve_widest`'s ``carry`` (pure, jit-able): the carry of a
    finished run. The arguments must be those ``carry`` was made with (its shapes are checked, not its
    values)."""
    return _lane_phase(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid, phase="rest", carry=carry)


def _lane_phase(x0s, params_batch, t1, settings, *, lanes, n_valid, phase, carry) -> LaneCarry:
    """:func:`_solve` of ``phase`` with ``settings``' crossing options and save grid to ``t1``."""
    form = _checked(settings)
    opts = dict(integrator_of(settings).options(settings), lanes=lanes, n_valid=n_valid)
    return _solve(x0s, params_batch, form, _save_times(t1, settings), phase=phase, carry=carry, **opts)


def lane_trajectories(params_batch: Params, t1, settings, carry: LaneCarry):
    """The labelled trajectories (:class:`~lbcs_jax.Trajectory`, leading axis n) of ``carry``'s rows, as
    :func:`lane_solve` returns them (pure, jit-able); rows of samples still running are not written."""
    _checked(settings)
    ts_saved, ys_saved, t_end, y_end, code, stats = lane_outputs(carry)
    label = jax.vmap(label_solution, (None, 0, 0, 0, 0, 0, 0, 0, None))
    ts = _save_times(t1, settings)
    return label(ts, ts_saved, ys_saved, t_end, y_end, crossing_results(code), stats, params_batch, settings)
