"""One sweep over many machines: ``lbcs sweep CONFIG --shard K/N`` and ``lbcs merge DIR... --out DIR``.

Shard K of N (1 ≤ K ≤ N) computes one contiguous block of **whole chunks** of the sweep
(:func:`shard_rows`): chunk c holds samples [c·chunk_size, (c + 1)·chunk_size) in every shard as in a
single run, and the last chunk is padded with the sweep's last sample in both, so each chunk is the
same compiled call on the same inputs as in a single run and its rows are the same bit for bit by
construction, not by the hope that a row never depends on the other samples of its chunk (docs/guide.md
warns that rows may move in rounding with ``chunk_size`` or ``lanes``; the tests found none here, with
or without lanes). Every process builds the inputs of the whole sweep from the config
(seeded, so the same everywhere) and sweeps its block with :func:`~lbcs_jax.sweep.sweep` into its
own folder: chunk files in ``DIR/chunks`` (fingerprinted, resumable), then ``DIR/shard.npz`` with the
rows and what they belong to:

- ``fingerprint``: :func:`sweep_fingerprint` of the whole sweep (normalised config, row schema and
  every input array), the same in every shard of one sweep;
- ``shard`` [K, N] and ``rows`` [lo, hi): the block, which must be the one :func:`shard_rows` gives;
- ``config``: the normalised config as JSON, from which :func:`merge_shards` rebuilds the inputs;
- ``checksum``: :func:`~lbcs_jax.store.fingerprint` of the above and of the rows, so a file whose rows
  were changed is refused;
- ``info``: the shard's timing, devices and package versions (JSON).

:func:`merge_shards` refuses, each with a one-line ``ValueError``, a folder without a finished shard,
a damaged file, shards of different sweeps or of different splits (N), a shard given twice and
missing shards; then it rebuilds the inputs, checks them against the fingerprint and writes
``samples.npz``, ``summary.json``, ``summary.csv`` and the figures with the code of a single run
(:func:`~lbcs_jax.sweep_config.write_outputs`). docs/cluster.md: SLURM job arrays, ``jax.distributed``.
"""

import json
import math
import re
import warnings
from pathlib import Path

import jax
import numpy as np

from .config_checks import prepare_out_dir
from .store import StoredFileError, atomic_savez, fingerprint, jsonable, load_npz, write_json
from .sweep import ROW_SCHEMA, SweepResult
from .sweep_config import (
    build_inputs,
    run_inputs,
    sweep_summary,
    validate_config,
    write_outputs,
)

SHARD_FILE = "shard.npz"
"""The file a finished shard writes into its folder (what :func:`merge_shards` reads)."""

_FIELDS = ("fingerprint", "shard", "rows", "config", "checksum", "info", *SweepResult._fields)
_TIMING = ("wall_time_s", "compute_s", "load_s", "n_computed", "n_loaded")
_VERSIONS = ("lbcs_jax", "jax", "jaxlib", "diffrax", "equinox", "numpy")


def parse_shard(text: str, *, label: str = "option '--shard'") -> tuple[int, int]:
    """``"K/N"`` as ``(K, N)`` with integers 1 ≤ K ≤ N; anything else is a one-line ``ValueError``."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if m is None or not 1 <= int(m.group(1)) <= int(m.group(2)):
        raise ValueError(f"{label}: must be K/N with integers 1 <= K <= N (shard K of N), got {str(text)!r}")
    return int(m.group(1)), int(m.group(2))


def _check_shard(shard) -> tuple[int, int]:
    ok = isinstance(shard, tuple | list) and len(shard) == 2
    ok = ok and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in shard)
    if not ok or not 1 <= shard[0] <= shard[1]:
        raise ValueError(f"shard must be (K, N) with integers 1 <= K <= N, got {shard!r}")
    return int(shard[0]), int(shard[1])


def shard_rows(n: int, chunk_size: int, k: int, n_shards: int) -> tuple[int, int]:
    """The samples [lo, hi) of shard ``k`` of ``n_shards`` (1-based) of a sweep of ``n`` samples.

    The ⌈n / chunk_size⌉ chunks are split into ``n_shards`` contiguous blocks whose sizes differ by at
    most one chunk: shard k has chunks ⌊(k − 1)·m / N⌋ … ⌊k·m / N⌋ − 1 (m chunks, N shards).

    Raises:
        ValueError: more shards than chunks (a shard is at least one whole chunk).
    """
    k, n_shards = _check_shard((k, n_shards))
    m = math.ceil(n / chunk_size)
    if n_shards > m:
        raise ValueError(
            f"shard {k}/{n_shards}: the sweep has only {m} chunk(s) (n = {n}, chunk_size = {chunk_size}) and a "
            f"shard is at least one whole chunk; use at most {m} shards or a smaller chunk_size"
        )
    return (k - 1) * m // n_shards * chunk_size, min(k * m // n_shards * chunk_size, n)


def config_json(cfg: dict) -> str:
    """A validated config as canonical JSON text (sorted keys, ``settings`` as a table without the
    fields left at ``None``, as TOML writes it) that :func:`~lbcs_jax.sweep_config.validate_config`
    reads back to the same config."""
    settings = {k: v for k, v in cfg["settings"]._asdict().items() if v is not None}
    return json.dumps(jsonable({**cfg, "settings": settings}), sort_keys=True, allow_nan=False)


def sweep_fingerprint(cfg: dict, inputs) -> str:
    """Fingerprint of a whole sweep: its normalised config, the row schema of
    :class:`~lbcs_jax.SweepResult` and every input array (``inputs`` = :func:`build_inputs` of ``cfg``)."""
    _, _, vals, x0s, pb = inputs
    leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(pb)]
    meta = {"config": config_json(cfg), "row_schema": [ROW_SCHEMA, *SweepResult._fields]}
    return fingerprint(meta, vals, x0s, *leaves)


def _checksum(fp: str, k: int, n_shards: int, lo: int, hi: int, rows: SweepResult) -> str:
    return fingerprint({"sweep": fp, "shard": [k, n_shards], "rows": [lo, hi]}, *rows)


def run_shard(
    cfg: dict, out_dir, *, shard: tuple[int, int], progress: bool = True, max_chunks=None, workers=None
) -> dict:
    """Compute shard ``shard = (K, N)`` of the sweep ``cfg`` into the folder ``out_dir``.

    Writes ``out_dir/chunks/`` (as :func:`~lbcs_jax.sweep.sweep`: resumable), then ``out_dir/shard.npz``
    (module docstring) and ``out_dir/summary.json`` (the shard's own counts and timing, with
    ``shard``: K, N, its rows and the sweep's fingerprint). An incomplete run (``max_chunks``) writes
    only summary.json, with ``complete: false``; rerunning resumes.

    Args:
        cfg: a validated sweep config (:func:`~lbcs_jax.sweep_config.load_config`).
        out_dir: the shard's folder (created if missing); one folder per shard.
        shard: (K, N), 1 ≤ K ≤ N ≤ the number of chunks.
        progress: show a progress bar.
        max_chunks: stop after this many new chunks (to test interruption).
        workers: chunks computed at once (default :func:`~lbcs_jax.sweep.default_workers`).

    Returns:
        The shard's summary (what summary.json holds).

    Raises:
        ValueError: a bad ``shard``, more shards than chunks, a folder holding another sweep or shard.
    """
    k, n_shards = _check_shard(shard)
    lo, hi = shard_rows(cfg["n"], cfg["chunk_size"], k, n_shards)
    out = prepare_out_dir(out_dir)
    inputs = build_inputs(cfg)
    fp = sweep_fingerprint(cfg, inputs)
    pb = jax.tree_util.tree_map(lambda a: a[lo:hi], inputs[4])
    res, summary = run_inputs(cfg, inputs[3][lo:hi], pb, out, progress=progress, max_chunks=max_chunks, workers=workers)
    summary["shard"] = {"k": k, "n_shards": n_shards, "rows": [lo, hi], "n_sweep": cfg["n"], "sweep_fingerprint": fp}
    if summary["complete"]:
        info = {key: summary[key] for key in _TIMING} | {
            "devices": summary["devices"],
            "provenance": summary["provenance"],
        }
        atomic_savez(
            out / SHARD_FILE,
            fingerprint=np.asarray(fp),
            shard=np.asarray([k, n_shards]),
            rows=np.asarray([lo, hi]),
            config=np.asarray(config_json(cfg)),
            checksum=np.asarray(_checksum(fp, k, n_shards, lo, hi, res)),
            info=np.asarray(json.dumps(jsonable(info), allow_nan=False)),
            **res._asdict(),
        )
    write_json(out / "summary.json", summary)
    return summary


def load_shard(folder) -> dict:
    """The finished shard in ``folder``, checked: a dict with ``dir``, ``fingerprint`` (the sweep's),
    ``k``, ``n_shards``, ``rows`` (lo, hi), ``config`` (JSON text), ``info`` (timing, devices,
    provenance) and ``res`` (its :class:`~lbcs_jax.SweepResult` rows).

    Raises:
        ValueError: no such folder, or no finished shard in it.
        StoredFileError: ``shard.npz`` cannot be read, lacks a field, holds other rows than its shard's,
            or its rows do not match their checksum (damaged or edited).
    """
    d = Path(folder)
    if not d.is_dir():
        raise ValueError(f"{str(folder)!r} is not a shard folder (no such folder)")
    f = d / SHARD_FILE
    if not f.is_file() and (d / "samples.npz").is_file():
        raise ValueError(
            f"{d} holds a whole sweep's result (samples.npz), not a shard (no {SHARD_FILE}): there is nothing "
            "to merge; 'lbcs merge' joins the folders of the runs of one sweep with --shard"
        )
    if not f.is_file():
        raise ValueError(
            f"{d} holds no finished shard (no {SHARD_FILE}): run its 'lbcs sweep CONFIG --shard K/N --out {d}' "
            "(again: it resumes) until it completes"
        )
    z = load_npz(f, fields=_FIELDS)
    try:
        fp, config = str(z["fingerprint"]), str(z["config"])
        k, n_shards = (int(v) for v in z["shard"])
        lo, hi = (int(v) for v in z["rows"])
        info = json.loads(str(z["info"]))
        cfg = json.loads(config)
        n, chunk_size = int(cfg["n"]), int(cfg["chunk_size"])
        want = shard_rows(n, chunk_size, k, n_shards)
    except (TypeError, ValueError, KeyError) as exc:
        raise StoredFileError(f"{f} cannot be read ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    if (lo, hi) != want:
        raise StoredFileError(f"{f} holds rows [{lo}, {hi}), not shard {k}/{n_shards}'s [{want[0]}, {want[1]})")
    res = SweepResult(*(z[name] for name in SweepResult._fields))
    if any(len(a) != hi - lo for a in res) or str(z["checksum"]) != _checksum(fp, k, n_shards, lo, hi, res):
        raise StoredFileError(f"{f} is damaged: its rows do not match their checksum")
    return {
        "dir": d,
        "fingerprint": fp,
        "k": k,
        "n_shards": n_shards,
        "rows": (lo, hi),
        "config": config,
        "info": info,
        "res": res,
    }


def _check_one_split(shards: list) -> None:
    """Refuse shards of different sweeps or splits, a shard given twice and missing shards."""
    first = shards[0]
    for s in shards[1:]:
        if s["fingerprint"] != first["fingerprint"]:
            raise ValueError(
                f"{first['dir']} and {s['dir']} belong to different sweeps (fingerprint {first['fingerprint']} != "
                f"{s['fingerprint']}); merge the shards of one sweep"
            )
        if s["n_shards"] != first["n_shards"]:
            raise ValueError(
                f"{first['dir']} is shard {first['k']}/{first['n_shards']} but {s['dir']} is shard "
                f"{s['k']}/{s['n_shards']}: shards of different splits overlap; merge the N shards of one split"
            )
    n_shards, seen = first["n_shards"], {}
    for s in shards:
        if s["k"] in seen:
            raise ValueError(f"shard {s['k']}/{n_shards} is given twice: {seen[s['k']]} and {s['dir']}")
        seen[s["k"]] = s["dir"]
    missing = [k for k in range(1, n_shards + 1) if k not in seen]
    if missing:
        shown = ", ".join(f"{k}/{n_shards}" for k in missing[:10]) + (", ..." if len(missing) > 10 else "")
        raise ValueError(f"missing shard(s) {shown}: {len(seen)} of the sweep's {n_shards} shards given")


def _check_merge_target(out: Path, fp: str) -> None:
    """Refuse an output folder that holds another sweep's files: a sweep run's ``chunks/``, or
    ``samples.npz``/``summary.json`` that are not an earlier merge of this sweep (fingerprint ``fp``).
    A merge would leave such a folder mixed (and a rerun of the other sweep would rewrite it)."""
    found = [name for name in ("chunks", "samples.npz", "summary.json") if (out / name).exists()]
    if not found:
        return
    if "chunks" not in found:
        try:
            merged = json.loads((out / "summary.json").read_text()).get("merged") or {}
        except (OSError, ValueError, AttributeError):
            merged = {}
        if merged.get("sweep_fingerprint") == fp:
            return  # this sweep merged before: the same files again
    raise ValueError(
        f"the output folder {str(out)!r} holds another sweep's files ({', '.join(found)}): merge into a new "
        "or empty folder"
    )


def merge_shards(dirs, out_dir) -> dict:
    """Merge the N shard folders ``dirs`` of one sweep into ``out_dir``, as a single run would write it.

    The rows are the shards' rows in sample order: bit-identical to a single run's (same chunks, same
    compiled calls; the same package versions and kind of device assumed, and warned about when the
    shards' versions differ). samples.npz, summary.csv and the figures are those of a single run;
    summary.json too, except ``wall_time_s``, ``compute_s``, ``load_s`` (sums over the shards: the
    process-seconds they took), ``samples_per_s`` (per process), ``devices`` (those of every shard),
    ``provenance`` (this process's) and the added ``merged`` (N, the fingerprint, the shard folders and
    the longest shard's wall time). With ``[rays]``, the bisection runs here.

    Raises:
        ValueError: one line: no folders, a folder without a finished shard, a damaged shard file
            (:class:`~lbcs_jax.store.StoredFileError`), shards of different sweeps or splits, a shard
            given twice, missing shards, ``out_dir`` a shard folder or a folder of another sweep
            (:func:`_check_merge_target`), or inputs that this installation rebuilds differently from
            the shards' (fingerprint).
        OSError: ``out_dir`` cannot be created or written.
    """
    dirs = list(dirs)
    if not dirs:
        raise ValueError("no shard folders to merge")
    shards = [load_shard(d) for d in dirs]
    _check_one_split(shards)
    target = Path(out_dir).absolute().resolve()
    for s in shards:
        if s["dir"].absolute().resolve() == target:
            raise ValueError(
                f"the output folder {str(out_dir)!r} is shard {s['k']}/{s['n_shards']}: merge into another"
            )
    if (Path(out_dir) / SHARD_FILE).exists():
        raise ValueError(f"the output folder {str(out_dir)!r} holds a shard ({SHARD_FILE}): merge into another")
    shards.sort(key=lambda s: s["k"])
    first = shards[0]
    try:
        cfg = validate_config(json.loads(first["config"]))
    except ValueError as exc:
        raise ValueError(f"{first['dir'] / SHARD_FILE}: its config cannot be used here: {exc}") from None
    inputs = build_inputs(cfg)
    fp = sweep_fingerprint(cfg, inputs)
    if fp != first["fingerprint"] or config_json(cfg) != first["config"]:
        raise ValueError(
            f"the shards' inputs are rebuilt differently here (fingerprint {fp} != {first['fingerprint']}): "
            "merge with the lbcs_jax and JAX versions that computed the shards"
        )
    _check_merge_target(Path(out_dir), fp)
    infos = [s["info"] for s in shards]
    versions = {tuple((p, (i.get("provenance") or {}).get(p)) for p in _VERSIONS) for i in infos}
    if len(versions) > 1:
        warnings.warn(
            "the shards were computed with different package versions "
            f"({'; '.join(', '.join(f'{p} {v}' for p, v in vs) for vs in sorted(versions, key=str))}): "
            "their rows may differ in rounding from a single run's",
            RuntimeWarning,
            stacklevel=2,
        )
    res = SweepResult(*(np.concatenate([getattr(s["res"], f) for s in shards]) for f in SweepResult._fields))
    timing = {key: sum(i[key] for i in infos) for key in _TIMING if key != "wall_time_s"}
    wall = sum(i["wall_time_s"] for i in infos)
    summary = sweep_summary(cfg, res, complete=True, timing=timing, wall_time_s=wall)
    summary["devices"] = sorted({d for i in infos for d in i["devices"]})
    summary["merged"] = {
        "n_shards": first["n_shards"],
        "sweep_fingerprint": fp,
        "shards": [str(s["dir"]) for s in shards],
        "max_wall_time_s": max(i["wall_time_s"] for i in infos),
    }
    out = prepare_out_dir(out_dir)
    return write_outputs(cfg, out, inputs, res, summary)
