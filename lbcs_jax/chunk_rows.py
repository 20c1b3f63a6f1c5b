"""The rows of one chunk of a sweep, by engine: one vmapped :func:`~lbcs_jax.simulate_batchable` (in
groups of ``lanes`` for the mirror model), or a persistent-lane engine of :mod:`lbcs_jax.engines`
(:func:`~lbcs_jax.engines.lane_engine`); with a verification partner, both integrations and their
comparison.

Each function here is pure and jit-able: :mod:`lbcs_jax.sweep` compiles them once per chunk shape. The
lane engines run in two phases (:func:`sweep_rows_widest`, then :func:`sweep_rows_rest` only where a
sample is still running: :class:`~lbcs_jax.engines.LaneEngine`), so that the crossing lanes' narrower
widths compile only when they are needed.
"""

import jax
import jax.numpy as jnp

from .engines import lane_engine as lane_engine  # re-exported: chunk_rows.lane_engine as before
from .params import Params
from .rows import SweepResult, trajectory_row
from .simulate import Settings, simulate_batchable, verify_trajectories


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
        trs = [
            lane_engine(x).solve(x0s, params_batch, t1, x, lanes=lanes, n_valid=n_valid)
            for x in _runs(settings, verify)
        ]
        return _rows_of(trs, params_batch, settings, verify)

    def one(x0, p):
        tr = simulate_batchable(x0, p, 0.0, t1, settings)
        if verify is not None:
            other = simulate_batchable(x0, p, 0.0, t1, verify)
            tr = verify_trajectories(tr, other, p, settings, verify)
        return trajectory_row(tr, p, settings)

    if lanes is None or x0s.shape[0] <= lanes:
        return jax.vmap(one)(x0s, params_batch)
    return in_groups(jax.vmap(one), x0s, params_batch, lanes, n_valid)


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
    of them narrower after its widest width (:meth:`~lbcs_jax.engines.LaneEngine.narrows`), which then
    compiles only when a straggler needs it."""
    engines = [lane_engine(x) for x in _runs(settings, verify)]
    if lanes is None or not all(engines):
        return False
    return any(e.narrows(lanes, n) for e in engines)


def sweep_rows_widest(x0s, params_batch: Params, t1, settings: Settings, *, verify=None, lanes: int, n_valid=None):
    """The lane engines of :func:`sweep_rows` (with :func:`narrows_later` options), each at its widest
    width only, up to where a narrower width would take over (jit-able).

    Args:
        x0s, params_batch, t1, settings, verify, lanes, n_valid: as :func:`sweep_rows`'.

    Returns:
        ``(carry, pending)``: per engine (``settings``, then ``verify``) its carry
        (:meth:`~lbcs_jax.engines.LaneEngine.widest`: a :class:`~lbcs_jax.crossing_lanes.LaneCarry` or
        finished trajectories), and whether a sample is still running (a bool array). Unless pending,
        :func:`sweep_rows_from` of ``carry`` gives :func:`sweep_rows`' rows, bitwise; else of
        :func:`sweep_rows_rest`'s carry.
    """
    carry, going = [], jnp.asarray(False)
    for x in _runs(settings, verify):
        e = lane_engine(x)
        c = e.widest(x0s, params_batch, t1, x, lanes=lanes, n_valid=n_valid)
        going = going | e.pending(c, n_valid)
        carry.append(c)
    return tuple(carry), going


def sweep_rows_rest(x0s, params_batch: Params, t1, settings: Settings, *, carry, verify=None, lanes: int, n_valid=None):
    """:func:`sweep_rows_widest`'s ``carry``, made with these same arguments, with every sample done
    (jit-able): each engine goes on from its carry (:meth:`~lbcs_jax.engines.LaneEngine.rest`)."""
    out = []
    for x, c in zip(_runs(settings, verify), carry, strict=True):
        out.append(lane_engine(x).rest(x0s, params_batch, t1, x, carry=c, lanes=lanes, n_valid=n_valid))
    return tuple(out)


def sweep_rows_from(x0s, params_batch: Params, t1, settings: Settings, *, carry, verify=None, lanes: int, n_valid=None):
    """The rows (:class:`SweepResult`) of a ``carry`` of :func:`sweep_rows_widest` or
    :func:`sweep_rows_rest` whose samples are done (jit-able; ``x0s``, ``lanes`` and ``n_valid`` unused,
    taken for the same call as theirs)."""
    trs = [
        lane_engine(x).trajectories(params_batch, t1, x, c) for x, c in zip(_runs(settings, verify), carry, strict=True)
    ]
    return _rows_of(trs, params_batch, settings, verify)


def in_groups(batched, x0s, params_batch, size: int, n_valid=None):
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
