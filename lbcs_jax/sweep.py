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

This module is the driver (:func:`sweep`: chunks, workers, devices, resume; :func:`roa_radius`, which
drives sweeps along rays). Its other concerns are modules of their own, whose names it re-exports:
the rows (:mod:`lbcs_jax.rows`), the chunk runners by engine (:mod:`lbcs_jax.chunk_rows`), the chunk
store (:mod:`lbcs_jax.chunk_store`), the questions (:mod:`lbcs_jax.questions`) and the samplers
(:mod:`lbcs_jax.samplers`).
"""

import math
import os
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .chunk_rows import lane_engine as lane_engine
from .chunk_rows import narrows_later, sweep_rows, sweep_rows_from, sweep_rows_rest, sweep_rows_widest
from .chunk_store import SweepJob, load_chunk, open_inputs, save_chunk, stored_chunk_size
from .params import Params, validate_params, validate_state
from .questions import RESOLVED, answer_counts
from .questions import question_answers as question_answers
from .questions import question_summary as question_summary
from .questions import roa_summary as roa_summary
from .questions import wilson_interval as wilson_interval
from .rows import ROW_SCHEMA as ROW_SCHEMA
from .rows import SweepResult
from .rows import certified_columns as certified_columns
from .rows import trajectory_row as trajectory_row
from .samplers import grid_2d as grid_2d
from .samplers import place
from .samplers import sample_box as sample_box
from .samplers import sample_log_uniform as sample_log_uniform
from .samplers import set_param_column as set_param_column
from .simulate import CONVERGED, Settings, verification_partner
from .store import FolderLock

# the names under which tests of the certificate columns and the answers read them
_certified_rows = certified_columns
_answer = answer_counts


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
    job = SweepJob(x0s, pb, float(t1), settings, vs, chunk_size, lanes)
    timing = {} if timing is None else timing
    if out_dir is None:
        return _sweep_in(job, None, progress, max_chunks, workers, timing)
    chunk_dir = Path(out_dir) / "chunks"
    if chunk_dir.exists() and not chunk_dir.is_dir():  # mkdir would say only "File exists"
        raise NotADirectoryError(f"cannot keep the sweep's chunks in {chunk_dir}: it exists and is not a folder")
    chunk_dir.mkdir(parents=True, exist_ok=True)
    with FolderLock(chunk_dir):
        return _sweep_in(job, chunk_dir, progress, max_chunks, workers, timing)


def _validated(x0s, params, t1, settings, verify, chunk_size, lanes, workers):
    """Checked and normalised inputs of :func:`sweep` (raises ``ValueError`` naming the bad one)."""
    batch, shape = np.shape(getattr(getattr(params, "gains", None), "eps", None)), np.shape(x0s)
    if batch and len(shape) == 2 and batch != shape[:1]:  # before JAX's "operands could not be broadcast"
        raise ValueError(
            f"params is a batch of shape {batch} but x0s has {shape[0]} starts: give one parameter set "
            f"(shared) or a batch of {shape[0]}, one per start"
        )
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


def _sweep_in(job: SweepJob, chunk_dir, progress, max_chunks, workers, timing) -> SweepResult:
    """The body of :func:`sweep` once its inputs are valid (and its folder claimed)."""
    n, chunk_size = job.n, job.chunk_size
    n_chunks = math.ceil(n / chunk_size)
    fp = open_inputs(chunk_dir, job) if chunk_dir is not None else None
    sharding = _device_sharding(chunk_size) if job.lanes is None else None
    workers = default_workers(sharding) if workers is None else workers
    t_load = time.perf_counter()
    rows: dict[int, SweepResult] = {}
    todo = []
    for c in range(n_chunks):
        loaded = load_chunk(chunk_dir, c, job, fp) if chunk_dir is not None else None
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


def _compute_chunks(job: SweepJob, todo, chunk_dir, fp, sharding, workers, rows, bar) -> None:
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
            save_chunk(chunk_dir, c, job, fp, res)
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
    stored = stored_chunk_size(Path(out_dir) / "chunks") if out_dir is not None else None
    if stored is not None:
        return stored
    devices = len(jax.local_devices())
    if lanes is None and devices > 1:  # each chunk is sharded over the devices: one wide chunk that divides
        return default_chunk_size(n, 1, multiple=devices)
    return default_chunk_size(n, default_workers() if workers is None else workers, multiple=lanes or 1)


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


# ---- ROA along rays -------------------------------------------------------------------------------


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
