"""Sampled-data sweeps (issue 36, item 3): the implemented loop over many starts and implementations.

:func:`sweep_implemented` runs :func:`lbcs_jax.sampled.simulate_implemented_batchable` over starts
``(n, 12)``, vmapped over chunks, with the controller's parameters and the
:class:`~lbcs_jax.implementation.Implementation` either shared or batched per sample (a leading axis of
length n on every leaf). It returns one row per sample (:data:`ROW_FIELDS`, numpy arrays) and, with
``out_dir``, writes ``samples.npz`` and ``summary.json`` atomically (:mod:`lbcs_jax.store`).
:func:`implemented_summary` turns the rows into the answers, each fraction with its Wilson interval
(:func:`lbcs_jax.questions.wilson_interval`).

Each sample runs on its own saved-time grid (its own ``save_every``, :func:`lbcs_jax.sampled.grid`, passed
per sample through the vmap), so a row is the single run's (:func:`lbcs_jax.sampled.simulate_implemented`
with that sample's start, parameters and implementation) bit for bit, whatever the chunking.

Seeds: with a shared implementation every sample gets its own noise and gust seed,
:func:`sample_seeds` of the implementation's ``seed`` (``per_sample_seeds=False`` keeps the one seed for
all); a batched implementation's seeds are used as given (a config derives them from its ``seed`` the
same way).

Not resumable: unlike :func:`lbcs_jax.sweep.sweep` no chunk files are kept; an interrupted sweep starts
again. A sampled run costs the same at every start (the scan covers the whole horizon, masked after the
stop), so a sweep's time is n × t1 × rate periods, predictable in advance.
"""

import math
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._precision import as_f64, require_x64
from .implementation import Implementation
from .params import Params, validate_params, validate_state
from .questions import wilson_interval
from .sampled import (
    CONSTRAINT_NAMES,
    CONVERGED,
    DEFAULT_METHOD,
    DEFAULT_SUBSTEPS,
    IMPLEMENTED_OUTCOMES,
    METHODS,
    NONFINITE,
    VIOLATED,
    grid,
    is_noisy,
    simulate_implemented_batchable,
)
from .simulate import Settings, run_settings
from .store import atomic_savez, fingerprint, provenance, write_json

ROW_FIELDS = (
    "outcome",
    "t_end",
    "final_distance",
    "reach_time",
    "violation_time",
    "violation_constraint",
    "violation_excess",
    "saturation_fraction",
    "rotor_saturation",
    "max_omega2",
    "n_samples",
    "n_held",
    "max_L_rise",
    "min_margin",
    "x_end",
)
"""Columns of the rows of :func:`sweep_implemented`: the :class:`~lbcs_jax.sampled.ImplementedRun` fields
of the same names, and ``reach_time``: the first saved time whose position lies within r_τ of τ (NaN:
never), on the sample's saved grid (``settings.n_save`` times)."""


def sample_seeds(seed: int, n: int) -> np.ndarray:
    """Per-sample noise/gust seeds (uint32 values as int64, shape (n,)) derived from one seed: sample i's
    is the same whatever n or the chunk size (numpy ``SeedSequence([seed, i])``)."""
    return np.array([np.random.SeedSequence([int(seed), i]).generate_state(1)[0] for i in range(n)], np.int64)


def _batched_imp(imp: Implementation) -> bool:
    return np.ndim(imp.seed) == 1


def broadcast_implementation(imp: Implementation, n: int) -> Implementation:
    """Every numeric leaf of an unbatched implementation given a leading axis of length ``n``."""
    return jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (n,) + np.shape(a)), imp)


def stack_implementations(imps) -> Implementation:
    """A batched implementation from a list of unbatched ones (they must agree on which fields are None)."""
    structs = {jax.tree.structure(i) for i in imps}
    if len(structs) != 1:
        raise ValueError("implementations to stack must agree on which fields are None (the pytree structure)")
    return jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *imps)


def take_implementation(imp: Implementation, i: int) -> Implementation:
    """Sample ``i`` of a batched implementation, as an unbatched (validated) one."""
    return Implementation(**{k: None if v is None else np.asarray(v)[i] for k, v in imp._asdict().items()})


def _row_of(x0, params, t1, imp, save_every, *, settings, method, substeps, noisy):
    run = simulate_implemented_batchable(
        x0, params, t1, imp, save_every, settings=settings, method=method, substeps=substeps, noisy=noisy
    )
    e = run.xs[:, 0:3] - params.target.tau
    inside = run.valid & (jnp.sqrt(jnp.sum(e * e, axis=-1)) <= params.target.radius)
    first = jnp.argmax(inside)
    reach = jnp.where(jnp.any(inside), run.ts[first], jnp.nan)
    return {k: (reach if k == "reach_time" else getattr(run, k)) for k in ROW_FIELDS}


def _chunk(x0s, pb, t1, ib, every, *, settings, method, substeps, noisy):
    row = partial(_row_of, settings=settings, method=method, substeps=substeps, noisy=noisy)
    return jax.vmap(row, in_axes=(0, 0, None, 0, 0))(x0s, pb, t1, ib, every)


_chunk_rows = jax.jit(_chunk, static_argnames=("settings", "method", "substeps", "noisy"))


def _validated(x0s, params, t1, imp, settings, chunk_size, method, substeps, per_sample_seeds):
    """Checked, batched inputs of :func:`sweep_implemented` (one-line ``ValueError`` naming the bad one)."""
    if not isinstance(imp, Implementation):
        raise ValueError(f"implementation must be an lbcs_jax.Implementation, got {type(imp).__name__}")
    if not isinstance(params, Params):
        raise ValueError(f"params must be an lbcs_jax.Params, got {type(params).__name__}")
    xa = np.asarray(x0s)
    if xa.ndim != 2 or xa.shape[1] != 12 or xa.shape[0] == 0:
        raise ValueError(f"x0s must have shape (n, 12) with n >= 1, got {xa.shape}")
    if xa.dtype != np.float64 and not np.issubdtype(xa.dtype, np.integer):
        raise ValueError(f"x0s has dtype {xa.dtype}; lbcs_jax computes in float64 only")
    n = xa.shape[0]
    pbatch = np.shape(params.gains.eps)
    if pbatch not in ((), (n,)):
        raise ValueError(f"params is a batch of shape {pbatch} but x0s has {n} starts: give one set or {n}")
    ibatch = np.shape(imp.seed)
    if ibatch not in ((), (n,)):
        raise ValueError(f"implementation is a batch of shape {ibatch} but x0s has {n} starts: give one or {n}")
    if imp.control_rate_hz is None:
        raise ValueError(
            "implementation.control_rate_hz is None: a sampled-data sweep needs a control rate "
            "(the continuous loop is lbcs_jax.sweep)"
        )
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    for name, v, lo in (("substeps", substeps, 1), ("chunk_size", 1 if chunk_size is None else chunk_size, 1)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if not (math.isfinite(float(t1)) and float(t1) > 0):
        raise ValueError(f"t1 must be a finite time > 0, got {t1}")
    s = Settings() if settings is None else settings
    if not isinstance(s, Settings):
        raise ValueError(f"settings must be an lbcs_jax.Settings, got {type(s).__name__}")
    s = run_settings(s)
    validate_params(params)
    x0s = np.asarray(validate_state(xa.astype(np.float64), params, name="x0s"))
    pb = (
        params if pbatch == (n,) else jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (n,) + np.shape(a)), params)
    )
    if _batched_imp(imp):
        ib = imp
    else:
        ib = broadcast_implementation(imp, n)
        if per_sample_seeds:
            ib = ib._replace(seed=sample_seeds(int(imp.seed), n))
    return x0s, pb, ib, s


def sweep_implemented(
    x0s,
    params: Params,
    t1: float,
    *,
    implementation: Implementation,
    settings: Settings | None = None,
    chunk_size: int | None = None,
    progress: bool = True,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
    per_sample_seeds: bool = True,
    out_dir=None,
    meta: dict | None = None,
) -> dict:
    """Run the implemented loop from every start; one row per sample.

    Args:
        x0s: initial states (n, 12), float64, strictly inside D(L).
        params: the controller's :class:`~lbcs_jax.Params`, shared or batched (leading axis n).
        t1: horizon, s, > 0.
        implementation: :class:`~lbcs_jax.implementation.Implementation` with ``control_rate_hz`` given,
            shared or batched (every leaf with a leading axis n: :func:`stack_implementations`).
        settings: :class:`~lbcs_jax.Settings` (default ``Settings()``): its ``n_save`` sets each sample's
            saved grid (``reach_time``), its settled-set tolerances define ``converged``.
        chunk_size: samples per compiled vmap call (default min(n, 64)); the last chunk is padded.
        progress: a tqdm bar over samples when more than one chunk runs.
        method, substeps: the integration between samples (as :func:`~lbcs_jax.sampled.simulate_implemented`).
        per_sample_seeds: with a shared implementation, give sample i the seed
            ``sample_seeds(implementation.seed, n)[i]`` (default) rather than the one seed.
        out_dir: if given, write ``samples.npz`` (starts, rows, the batched implementation's leaves) and
            ``summary.json`` (:func:`implemented_summary`, timing, provenance, a fingerprint of the inputs)
            there, atomically. Not resumable.
        meta: extra JSON-able entries for summary.json (e.g. the config).

    Returns:
        dict of numpy arrays, :data:`ROW_FIELDS` (each with leading axis n), plus ``seed`` (n,) (the
        per-sample seeds used) and ``wall_time_s``.

    Raises:
        ValueError: one line naming the bad input (shape, batch size, dtype, a missing control rate).
    """
    require_x64()
    x0s, pb, ib, s = _validated(
        x0s, params, t1, implementation, settings, chunk_size, method, substeps, per_sample_seeds
    )
    n = x0s.shape[0]
    cs = min(n, 64) if chunk_size is None else int(chunk_size)
    rates = np.asarray(ib.control_rate_hz, float)
    every = np.array([grid(t1, r, s.n_save) for r in rates], np.int32)
    t = time.perf_counter()
    parts = []
    bar = None
    n_chunks = math.ceil(n / cs)
    if progress and n_chunks > 1:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, unit="sample", desc="sweep_implemented", smoothing=0.1)
    try:
        noisy = is_noisy(ib)  # the whole sweep's: one compilation for every chunk
        for c in range(n_chunks):
            idx = np.arange(c * cs, min(n, (c + 1) * cs))
            pad = np.concatenate([idx, np.full(cs - len(idx), idx[-1])])  # one compilation for every chunk
            rows = _chunk_rows(
                jnp.asarray(x0s[pad]),
                jax.tree.map(lambda a, p=pad: jnp.asarray(np.asarray(a)[p]), pb),
                as_f64(t1),
                jax.tree.map(lambda a, p=pad: jnp.asarray(np.asarray(a)[p]), ib),
                jnp.asarray(every[pad]),
                settings=s,
                method=method,
                substeps=substeps,
                noisy=noisy,
            )
            parts.append({k: np.asarray(v)[: len(idx)] for k, v in rows.items()})
            if bar is not None:
                bar.update(len(idx))
    finally:
        if bar is not None:
            bar.close()
    out = {k: np.concatenate([p[k] for p in parts]) for k in ROW_FIELDS}
    out["seed"] = np.asarray(ib.seed)
    out["wall_time_s"] = time.perf_counter() - t
    if out_dir is not None:
        write_implemented(out_dir, x0s, pb, ib, out, t1=float(t1), settings=s, meta=meta)
    return out


def reached(rows) -> np.ndarray:
    """(n,) bool: the samples that reached the target ball safely: a saved position within r_τ
    (finite ``reach_time``) and no violation over the whole run. A violated sample never counts as
    reached, even where it passed through the ball before it left D(L)."""
    return np.isfinite(np.asarray(rows["reach_time"], float)) & (np.asarray(rows["outcome"]) != VIOLATED)


def _fraction(k: int, m: int) -> dict:
    lo, hi = wilson_interval(int(k), int(m))
    return {"k": int(k), "n": int(m), "fraction": float(k / m) if m else None, "ci_low": lo, "ci_high": hi}


def implemented_summary(rows) -> dict:
    """The answers of a sampled-data sweep's rows, each fraction with a Wilson 95 % interval.

    Denominators: a sample is *resolved* when it ended ``violated``, ``converged`` or ``not_converged``;
    ``nonfinite`` samples (the state overflowed within a period before any bound was crossed) are counted in
    ``n_unresolved`` and in no fraction.

    - ``violation``: ``overall`` = violated / resolved; ``by_constraint[name]`` = the samples whose *first*
      bound crossed is ``name`` (:data:`~lbcs_jax.sampled.CONSTRAINT_NAMES`) / resolved (they add up to
      the overall count).
    - ``reach``: reached safely (:func:`reached`: within r_τ at a saved time and never violated) / resolved;
      ``reach_given_no_violation``: the same count / the resolved samples that did not violate (NaN
      fraction, interval (0, 1) when every sample violated).
    - ``settle``: ``converged`` (inside the settled set of :class:`~lbcs_jax.Settings` at t1, which implies
      no violation) / resolved.
    - ``saturation``: mean and max over samples of the fraction of control periods with some rotor clipped.
    - ``violation_time``: min, median, max over the violated samples (s).
    """
    o = np.asarray(rows["outcome"])
    n = int(o.size)
    resolved = o != NONFINITE
    m = int(resolved.sum())
    viol = resolved & (o == VIOLATED)
    vc = np.asarray(rows["violation_constraint"])
    reach = reached(rows) & resolved
    safe = resolved & ~viol
    sat = np.asarray(rows["saturation_fraction"], float)
    vt = np.asarray(rows["violation_time"], float)[viol]
    return {
        "n": n,
        "n_resolved": m,
        "n_unresolved": n - m,
        "counts": {name: int(np.sum(o == i)) for i, name in enumerate(IMPLEMENTED_OUTCOMES)},
        "violation": {
            "overall": _fraction(viol.sum(), m),
            "by_constraint": {c: _fraction(np.sum(viol & (vc == i)), m) for i, c in enumerate(CONSTRAINT_NAMES)},
        },
        "reach": _fraction(reach.sum(), m),
        "reach_given_no_violation": _fraction(reach.sum(), safe.sum()),
        "settle": _fraction(np.sum(resolved & (o == CONVERGED)), m),
        "saturation": {
            "mean": float(sat.mean()) if n else None,
            "max": float(sat.max()) if n else None,
        },
        "violation_time": {
            "min": float(vt.min()) if vt.size else None,
            "median": float(np.median(vt)) if vt.size else None,
            "max": float(vt.max()) if vt.size else None,
        },
    }


def format_summary(summary: dict) -> str:
    """A few lines for a terminal: each fraction with its interval, the constraints that were crossed."""

    def f(a):
        return "n/a" if a["fraction"] is None else f"{a['fraction']:.3f} [{a['ci_low']:.3f}, {a['ci_high']:.3f}]"

    v = summary["violation"]
    lines = [
        f"samples: {summary['n']} ({summary['n_unresolved']} nonfinite); counts: "
        + ", ".join(f"{k} {c}" for k, c in summary["counts"].items() if c),
        f"violated: {f(v['overall'])} ({v['overall']['k']}/{v['overall']['n']})",
    ]
    for c, a in v["by_constraint"].items():
        if a["k"]:
            lines.append(f"  first bound crossed {c}: {f(a)} ({a['k']}/{a['n']})")
    lines += [
        f"reached r_tau safely: {f(summary['reach'])}; given no violation: {f(summary['reach_given_no_violation'])}",
        f"settled (converged): {f(summary['settle'])}",
        f"rotor saturation, fraction of periods: mean {summary['saturation']['mean']:.3f}, "
        f"max {summary['saturation']['max']:.3f}",
    ]
    return "\n".join(lines)


def write_implemented(out_dir, x0s, pb, ib, rows, *, t1: float, settings: Settings, meta=None) -> dict:
    """Write ``samples.npz`` and ``summary.json`` of a sampled-data sweep into ``out_dir`` (atomically);
    return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    imp_leaves = {f"implementation.{k}": np.asarray(v) for k, v in ib._asdict().items() if v is not None}
    par_leaves = {
        "param." + jax.tree_util.keystr(k).replace("'", "").strip("."): np.asarray(v)
        for k, v in jax.tree_util.tree_leaves_with_path(pb)
    }
    rows_np = {k: np.asarray(v) for k, v in rows.items() if k != "wall_time_s"}
    fp = fingerprint({"t1": t1, "settings": settings._asdict()}, x0s, *imp_leaves.values(), *par_leaves.values())
    label = np.asarray(IMPLEMENTED_OUTCOMES, dtype=object)[rows_np["outcome"]].astype(str)
    atomic_savez(out / "samples.npz", x0s=x0s, label=label, **rows_np, **imp_leaves, **par_leaves)
    summary = implemented_summary(rows)
    summary.update(
        kind="implemented",
        t1=t1,
        settings=settings._asdict(),
        wall_time_s=float(rows.get("wall_time_s", float("nan"))),
        fingerprint=fp,
        devices=[str(d) for d in jax.local_devices()],
        provenance=provenance(),
        **(meta or {}),
    )
    write_json(out / "summary.json", summary)
    return summary
