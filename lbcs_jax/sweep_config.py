"""``lbcs sweep CONFIG.toml``: a strict TOML schema, the run, and its files.

Every key is checked: an unknown key or a bad value is a one-line ``ValueError`` naming the key
(and, through :func:`load_config`, the file). See ``studies/configs/*.toml`` for examples and
docs/guide.md ("Sweeps and regions of attraction") for the schema. The values are read by the strict
typed reader of :mod:`lbcs_jax.config_checks`, shared with ``lbcs tune`` and the CLI flags (this module
re-exports the names of it that others import from here), and the memory a sweep would allocate
(inputs, per-sample rows and one chunk of saved trajectories: :func:`sweep_memory_bytes`) is checked
against this machine's physical memory before anything is allocated.

Files are written atomically (:mod:`lbcs_jax.store`: a temporary file in the same folder, then
``os.replace``), and JSON is strict: non-finite numbers (NaN, ±inf) are written as ``null``
(:func:`lbcs_jax.store.jsonable`), so any JSON parser reads the files. For example a ray of ``rays.high``
is ``null`` where ``r_max`` itself was attracted (``inf`` in :func:`~lbcs_jax.sweep.roa_radius`).
"""

import csv
import io
import math
import re
import time
from pathlib import Path

import jax
import numpy as np

from .config_checks import MAX_STEPS_MAX as MAX_STEPS_MAX
from .config_checks import (
    check_bool,
    check_gains_table,
    check_list,
    check_params_table,
    check_scenario,
    check_seed,
    check_state_names,
    check_str,
    check_table,
    fail,
    load_validated,
    need,
    reject_unknown,
    show_value,
)
from .config_checks import check_int as check_int
from .config_checks import check_memory as check_memory
from .config_checks import check_number as check_number
from .config_checks import check_settings_table as check_settings_table
from .config_checks import prepare_out_dir as prepare_out_dir
from .config_checks import read_toml as read_toml
from .config_checks import remove_empty_dirs as remove_empty_dirs
from .implementation import Implementation
from .implemented_sweep import format_summary, sample_seeds, sweep_implemented
from .params import PARAM_SHAPES, STATE_NAMES, scenario
from .simulate import OUTCOMES, Settings
from .store import atomic_savez, atomic_write_text, provenance, write_json
from .sweep import (
    broadcast_params,
    grid_2d,
    place,
    roa_radius,
    roa_summary,
    sample_box,
    sample_log_uniform,
    set_param_column,
    sweep,
)

_TOP = {
    "scenario",
    "t1",
    "n",
    "seed",
    "chunk_size",
    "lanes",
    "verify",
    "state",
    "sampler",
    "params",
    "gains",
    "settings",
    "rays",
    "implementation",
}
_SAMPLER = {"kind", "coords", "low", "high", "num", "relative_to_target"}
_SAMPLER_KINDS = ("uniform", "lhs", "gaussian", "grid")
_RAYS = {"directions", "r_max", "n_bisect", "coords"}
_PARAM_FLOATS = sum(math.prod(s) for g in PARAM_SHAPES.values() for s in g.values())  # per-sample params
_ROW_FLOATS = 40  # one SweepResult row (20 fields, some of them vectors), rounded up


def sweep_memory_bytes(n: int, k: int, chunk_size: int, n_save: int, verify: bool, rays: int = 0) -> int:
    """Lower bound of what :func:`run_config` allocates: inputs and rows of n samples, one chunk of
    ``chunk_size`` saved trajectories (``n_save`` × 12 float64; twice with ``verify``) and one batch
    of ``rays`` ray trajectories."""
    per_sample = (12 + k + _PARAM_FLOATS + _ROW_FLOATS) * 8
    traj = n_save * 12 * 8 * (2 if verify else 1)
    return n * per_sample + (chunk_size + rays) * traj


# ---- the sweep config ---------------------------------------------------------------------------


def load_config(path) -> dict:
    """Parse and validate a sweep config; return a normalised dict. Every error is a one-line
    ``ValueError`` that names the file and the key (``OSError`` if the file cannot be read)."""
    return load_validated(path, validate_config)


def validate_sampler(smp: dict) -> dict:
    """Check a ``[sampler]`` table (kind, coords, low, high, num, relative_to_target)."""
    smp = check_table(smp, "sampler")
    reject_unknown(smp, _SAMPLER, "sampler.")
    kind = check_str(smp.get("kind", "uniform"), "sampler.kind", _SAMPLER_KINDS)
    need("coords" in smp, "sampler.coords", "must be a non-empty list of state names")
    coords = check_state_names(smp["coords"], "sampler.coords")
    low = check_list(smp.get("low"), "sampler.low", check_number, length=len(coords))
    high = check_list(smp.get("high"), "sampler.high", check_number, length=len(coords))
    need(all(h > lo for lo, h in zip(low, high, strict=True)), "sampler.high", "empty sampler box: need high > low")
    out = {
        "kind": kind,
        "coords": coords,
        "low": low,
        "high": high,
        "relative_to_target": check_bool(smp.get("relative_to_target", True), "sampler.relative_to_target"),
    }
    if kind == "grid":
        need(len(coords) == 2, "sampler.coords", "a grid sampler takes exactly two coordinates")
        need("num" in smp, "sampler.num", "a grid sampler needs num = [k1, k2], two integers > 1")
        out["num"] = check_list(smp["num"], "sampler.num", lambda x, k: check_int(x, k, gt=1), length=2)
    else:
        need("num" not in smp, "sampler.num", 'only a grid sampler (kind = "grid") takes num')
    return out


def validate_start_tables(cfg: dict) -> tuple[dict, dict]:
    """The ``[state]`` and (required) ``[sampler]`` tables, shared by ``lbcs sweep`` and ``lbcs tune``."""
    state = check_table(cfg.get("state", {}), "state")
    reject_unknown(state, set(STATE_NAMES), "state.")
    state = {k: check_number(v, f"state.{k}") for k, v in state.items()}
    need("sampler" in cfg, "sampler", "a [sampler] table is required")
    return state, validate_sampler(cfg["sampler"])


def validate_config(cfg: dict) -> dict:
    """Check every key of a parsed sweep config (``ValueError`` naming the key); normalise it."""
    cfg = check_table(cfg, "")
    reject_unknown(cfg, _TOP, "")
    out = {
        "scenario": check_scenario(cfg.get("scenario", 1)),
        "t1": check_number(cfg.get("t1", 60.0), "t1", gt=0),
        "n": check_int(cfg.get("n", 64), "n", ge=1),
        "seed": check_seed(cfg.get("seed", 0), "seed"),
        "chunk_size": check_int(cfg.get("chunk_size", 256), "chunk_size", ge=1),
        "lanes": check_int(cfg.get("lanes", 16), "lanes", ge=1),
        "verify": check_bool(cfg.get("verify", False), "verify"),
    }

    out["state"], out["sampler"] = validate_start_tables(cfg)
    coords = out["sampler"]["coords"]
    if out["sampler"]["kind"] == "grid":
        num = out["sampler"]["num"]
        need(
            "n" not in cfg or out["n"] == num[0] * num[1],
            "n",
            f"a grid sampler runs num[0]·num[1] = {num[0] * num[1]} samples; drop n or set it to that",
        )
        out["n"] = num[0] * num[1]

    params = check_params_table(cfg.get("params", {}))
    out["params"] = params
    out["gains"] = check_gains_table(cfg.get("gains", {}))
    out["settings"] = check_settings_table(cfg.get("settings", {}), Settings())

    n_rays = 0
    if "rays" in cfg:
        rays = check_table(cfg["rays"], "rays")
        reject_unknown(rays, _RAYS, "rays.")
        rc = rays.get("coords", coords[:2])
        need(
            "coords" in rays or len(rc) == 2,
            "rays.coords",
            "rays are drawn in a plane: give two coordinates (the sampler has only one)",
        )
        out["rays"] = {
            "coords": check_state_names(rc, "rays.coords", length=2),
            "directions": check_int(rays.get("directions", 8), "rays.directions", ge=1),
            "r_max": check_number(rays.get("r_max", 1.0), "rays.r_max", gt=0),
            "n_bisect": check_int(rays.get("n_bisect", 6), "rays.n_bisect", ge=0, le=64),
        }
        n_rays = out["rays"]["directions"]
    if "implementation" in cfg:
        need("rays" not in cfg, "rays", "a sampled-data sweep ([implementation]) has no [rays] bisection; drop one")
        need(not out["verify"], "verify", "a sampled-data sweep ([implementation]) has no verification partner")
        out["implementation"] = check_implementation_table(cfg["implementation"])
    nbytes = sweep_memory_bytes(out["n"], len(coords), out["chunk_size"], out["settings"].n_save, out["verify"], n_rays)
    keys = ["n", "chunk_size", "settings.n_save"] + (["rays.directions"] if n_rays else [])
    check_memory(nbytes, "the sweep", keys)
    # Build everything once so that bad values fail now, with the key named.
    try:
        scenario(out["scenario"], **params)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"config key 'params': {exc}") from None
    return out


_IMP_SHAPES = {
    "control_rate_hz": (),
    "delay_periods": (),
    "thrust_to_weight": (),
    "k_F": (),
    "k_M": (),
    "m_factor": (),
    "inertia_factor": (3,),
    "l_factor": (),
    "kappa_factor": (6,),
    "wind": (3,),
    "wind_speed": (3,),
    "drag": (),
    "gust_amplitude": (),
    "gust_bandwidth_hz": (),
    "noise_std": (12,),
}
_IMP_DISTRIBUTIONS = ("uniform", "log_uniform")
_IMP_KEY = re.compile(r"^([A-Za-z_]\w*)(?:\[(\d+)\])?$")


def check_implementation_table(imp, key: str = "implementation") -> dict:
    """An ``[implementation]`` table: :class:`~lbcs_jax.Implementation` fields (not ``seed``: the
    per-sample seeds come from the config's ``seed``), each a fixed value (a number, or a list for a
    vector field) or a per-sample range ``{uniform = [low, high]}`` / ``{log_uniform = [low, high]}``;
    ``"name[i]"`` names one entry of a vector field. ``wind_speed`` (m/s, earth frame) with ``drag``
    (½ρC_dA, kg/m) is the wind as a speed: force = drag·|v|·v, per sample (instead of ``wind``, N).

    Returns ``{"fixed": {field: value}, "sampled": {"name" or "name[i]": (distribution, low, high)}}``;
    every bad value is a one-line ``ValueError`` naming the key (the fixed values are checked by
    building an ``Implementation``)."""
    imp = check_table(imp, key)
    fixed: dict = {}
    sampled: dict = {}
    for k, v in imp.items():
        kk = f"{key}.{k}"
        m = _IMP_KEY.match(k)
        if m is None or m.group(1) not in _IMP_SHAPES:
            extra = " (the noise and gust seeds come from the config's seed)" if k == "seed" else ""
            fail(kk, f"must name an implementation field, one of {sorted(_IMP_SHAPES)}{extra}")
        name, idx, shape = m.group(1), m.group(2), _IMP_SHAPES[m.group(1)]
        if idx is not None and not (shape and int(idx) < shape[0]):
            fail(kk, f"index out of range: {name} has {shape[0] if shape else 'no'} entries")
        if isinstance(v, dict):
            reject_unknown(v, set(_IMP_DISTRIBUTIONS), f"{kk}.")
            need(len(v) == 1, kk, "a sampled range is {uniform = [low, high]} or {log_uniform = [low, high]}")
            ((dist, rng),) = v.items()
            need(name != "delay_periods", kk, "delay_periods is 0 or 1: give it as a fixed integer")
            need(
                not shape or idx is not None,
                kk,
                f"{name} has {shape[0] if shape else 0} entries: sample one, e.g. '{name}[0]'",
            )
            lo, hi = check_list(rng, f"{kk}.{dist}", check_number, length=2)
            need(lo < hi, f"{kk}.{dist}", f"must be [low, high] with low < high, got {show_value(rng)}")
            if dist == "log_uniform":
                need(lo > 0, f"{kk}.{dist}", f"log_uniform needs 0 < low, got {show_value(rng)}")
            sampled[k] = (dist, lo, hi)
        elif idx is not None:
            fixed.setdefault(name, {})[int(idx)] = check_number(v, kk)
        elif shape:
            fixed[name] = check_list(v, kk, check_number, length=shape[0])
        elif name == "delay_periods":
            fixed[name] = check_int(v, kk, ge=0, le=1)
        else:
            fixed[name] = check_number(v, kk)
    need(
        "control_rate_hz" in fixed or "control_rate_hz" in sampled,
        f"{key}.control_rate_hz",
        "a sampled-data sweep needs a control rate (Hz)",
    )
    wind_keys = [k for k in imp if k.split("[")[0] == "wind"]
    speed_keys = [k for k in imp if k.split("[")[0] == "wind_speed"]
    need(
        not (wind_keys and speed_keys),
        f"{key}.{(wind_keys or ['wind'])[0]}",
        "give the wind as a force (wind, N) or as a speed (wind_speed, m/s, with drag), not both",
    )
    need(not speed_keys or "drag" in imp, f"{key}.drag", "wind_speed needs drag = 0.5*rho*C_d*A (kg/m)")
    need("drag" not in imp or speed_keys, f"{key}.drag", "drag only converts wind_speed; give wind_speed too")
    # the fixed values, and each sampled range's two ends, must make a valid Implementation
    for k, ends in [(None, (None,)), *((k, (lo, hi)) for k, (_, lo, hi) in sampled.items())]:
        for end in ends:
            try:
                implementation_of(fixed, {} if k is None else {k: np.array([end])}, 1)
            except ValueError as exc:
                m = re.search(r"implementation\.(\w+)", str(exc))
                bad = k if k is not None else (m.group(1) if m else "")
                raise ValueError(f"config key {key + '.' + bad!r}: {str(exc).split(' ', 1)[-1]}") from None
    return {"fixed": fixed, "sampled": sampled}


def implementation_of(fixed: dict, sampled_values: dict, n: int, seeds=None) -> Implementation:
    """The batched (n samples) :class:`~lbcs_jax.Implementation` of a validated table's ``fixed`` values
    with ``sampled_values`` (``{"name" or "name[i]": (n,) array}``) set per sample; ``wind_speed`` and
    ``drag`` become ``wind`` = drag·|v|·v (N)."""
    defaults = Implementation()._asdict()
    cols = {}
    for name, shape in _IMP_SHAPES.items():
        d = defaults.get(name, 0.0)
        if name in fixed and isinstance(fixed[name], dict):  # entries over the default
            v = np.array(np.broadcast_to(np.asarray(0.0 if d is None else d, float), shape))
            for i, x in fixed[name].items():
                v[i] = x
        elif name in fixed:
            v = np.asarray(fixed[name], float)
        else:
            v = None if d is None else np.asarray(d, float)
        cols[name] = None if v is None else np.array(np.broadcast_to(v, (n,) + shape))
    for k, vals in sampled_values.items():
        m = _IMP_KEY.match(k)
        name, idx = m.group(1), m.group(2)
        if cols[name] is None:
            cols[name] = np.zeros((n,) + _IMP_SHAPES[name])
        if idx is None:
            cols[name][:] = np.asarray(vals, float)
        else:
            cols[name][:, int(idx)] = vals
    speed, drag = cols.pop("wind_speed"), cols.pop("drag")
    if np.any(speed != 0):
        cols["wind"] = drag[:, None] * np.linalg.norm(speed, axis=1, keepdims=True) * speed
    cols["delay_periods"] = cols["delay_periods"].astype(np.int64)
    cols["seed"] = np.zeros(n, np.int64) if seeds is None else np.asarray(seeds, np.int64)
    return Implementation(**cols)


def sample_implementation(table: dict, n: int, seed: int) -> tuple[Implementation, dict]:
    """A validated ``[implementation]`` table drawn for n samples: (batched Implementation, the sampled
    columns). Range j (in sorted key order) is drawn from ``fold_in(PRNGKey(seed), 2)`` then ``fold_in(j)``;
    the per-sample noise and gust seeds are :func:`lbcs_jax.implemented_sweep.sample_seeds` of ``seed``."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 2)
    vals = {}
    for j, (k, (dist, lo, hi)) in enumerate(sorted(table["sampled"].items())):
        kj = jax.random.fold_in(key, j)
        if dist == "log_uniform":
            vals[k] = sample_log_uniform(kj, n, lo, hi)
        else:
            vals[k] = lo + (hi - lo) * np.asarray(jax.random.uniform(kj, (n,), jax.numpy.float64))
    return implementation_of(table["fixed"], vals, n, sample_seeds(seed, n)), vals


def sample_states(sampler: dict, state: dict, n: int, key, params):
    """(base state (12,), sampled values (n, k), initial states (n, 12)) for a validated
    ``[sampler]`` and ``[state]``; ``state`` offsets x, y, z from τ when relative."""
    base = np.zeros(12)
    base[:3] = np.asarray(params.target.tau)
    for name, v in state.items():
        i = STATE_NAMES.index(name)
        base[i] = (float(params.target.tau[i]) + v) if (i < 3 and sampler["relative_to_target"]) else v
    if sampler["kind"] == "grid":
        vals = grid_2d(sampler["low"], sampler["high"], sampler["num"])
    else:
        vals = sample_box(key, n, sampler["low"], sampler["high"], kind=sampler["kind"])
    return base, vals, place(base, sampler["coords"], vals, params, relative_to_target=sampler["relative_to_target"])


def build_inputs(cfg: dict):
    """Samples (x0s (n, 12)) and per-sample params from a validated config."""
    sc = scenario(cfg["scenario"], t1=cfg["t1"], **cfg["params"])
    key = jax.random.PRNGKey(cfg["seed"])
    k_state, k_gain = jax.random.split(key)
    base, vals, x0s = sample_states(cfg["sampler"], cfg["state"], cfg["n"], k_state, sc.params)
    pb = broadcast_params(sc.params, x0s.shape[0])
    for j, (field, (lo, hi)) in enumerate(sorted(cfg["gains"].items())):
        try:
            pb = set_param_column(
                pb, f"gains.{field}", sample_log_uniform(jax.random.fold_in(k_gain, j), x0s.shape[0], lo, hi)
            )
        except ValueError as exc:
            raise ValueError(f"config key 'gains.{field}': {exc}") from exc
    return sc, base, vals, x0s, pb


def sweep_summary(cfg: dict, res, *, complete: bool, timing: dict, wall_time_s: float) -> dict:
    """The summary of a sweep's rows ``res`` (:func:`~lbcs_jax.sweep.roa_summary` with the questions),
    with the run's timing (``timing`` as filled by :func:`~lbcs_jax.sweep.sweep`), horizon, settings,
    devices and provenance."""
    summary = roa_summary(res, t1=cfg["t1"])
    computed, compute_s = timing["n_computed"], timing["compute_s"]
    summary.update(
        complete=complete,
        # A rerun that only loads stored chunks computes nothing: its rate is not a rate of this sweep.
        wall_time_s=wall_time_s,
        compute_s=compute_s,
        load_s=timing["load_s"],
        n_computed=computed,
        n_loaded=timing["n_loaded"],
        samples_per_s=computed / compute_s if computed and compute_s > 0 else None,
        t1=cfg["t1"],
        scenario=cfg["scenario"],
        settings=cfg["settings"]._asdict(),
        devices=[str(d) for d in jax.local_devices()],
        provenance=provenance(),
    )
    return summary


def run_inputs(cfg: dict, x0s, pb, out: Path, *, progress: bool = True, max_chunks=None, workers=None):
    """Sweep the samples ``x0s`` with per-sample params ``pb`` under ``cfg``'s horizon, settings,
    chunks and lanes, with chunk files in ``out/chunks``; return ``(rows, summary)``
    (:func:`sweep_summary`, ``complete`` when every sample has its row)."""
    t = time.perf_counter()
    timing: dict = {}
    res = sweep(
        x0s,
        pb,
        cfg["t1"],
        settings=cfg["settings"],
        verify=cfg["verify"],
        chunk_size=cfg["chunk_size"],
        lanes=cfg["lanes"],
        out_dir=out,
        progress=progress,
        max_chunks=max_chunks,
        workers=workers,
        timing=timing,
    )
    wall = time.perf_counter() - t
    complete = len(res.outcome) == len(x0s)
    return res, sweep_summary(cfg, res, complete=complete, timing=timing, wall_time_s=wall)


def run_config(cfg: dict, out_dir, *, progress: bool = True, max_chunks=None, workers: int | None = None) -> dict:
    """Run a validated config; write samples.npz, summary.json, summary.csv and figures.

    Every file is written atomically; summary.json is strict JSON (non-finite numbers as ``null``).
    An incomplete run (``max_chunks``) writes only summary.json, with ``complete: false``.
    """
    out = prepare_out_dir(out_dir)
    if "implementation" in cfg:
        return run_implemented_config(cfg, out, progress=progress)
    inputs = build_inputs(cfg)
    res, summary = run_inputs(cfg, inputs[3], inputs[4], out, progress=progress, max_chunks=max_chunks, workers=workers)
    if not summary["complete"]:
        write_json(out / "summary.json", summary)
        return summary
    return write_outputs(cfg, out, inputs, res, summary)


def run_implemented_config(cfg: dict, out_dir, *, progress: bool = True) -> dict:
    """Run a validated config with an ``[implementation]`` table through
    :func:`~lbcs_jax.implemented_sweep.sweep_implemented`; write samples.npz and summary.json (with the
    sampled implementation columns and the config) into ``out_dir``; return the summary, whose
    ``text`` is :func:`~lbcs_jax.implemented_sweep.format_summary`. Not resumable."""
    out = prepare_out_dir(out_dir)
    sc, _, vals, x0s, pb = build_inputs(cfg)
    imp, _ = sample_implementation(cfg["implementation"], len(x0s), cfg["seed"])
    meta = {
        "scenario": cfg["scenario"],
        "config": {k: v for k, v in cfg.items() if k != "settings"},
        "complete": True,
    }
    rows = sweep_implemented(
        x0s,
        pb,
        cfg["t1"],
        implementation=imp,
        settings=cfg["settings"],
        chunk_size=min(cfg["chunk_size"], len(x0s)),
        progress=progress,
        out_dir=out,
        meta=meta,
    )
    summary = read_summary(out)
    summary["text"] = format_summary(summary)
    summary["rows"] = rows
    return summary


def read_summary(out) -> dict:
    """``out/summary.json`` as a dict."""
    import json

    return json.loads((Path(out) / "summary.json").read_text())


def run_configs(jobs, *, progress: bool = True, workers: int | None = None):
    """Run validated configs one after the other, as :func:`run_config` each, writing a run's files
    in a background thread while the next one sweeps.

    Why: writing a folder (samples, summaries, three figures) is about half a second of one core's
    Python (matplotlib), and a sweep leaves a core idle at its end (its last chunk) and between runs;
    overlapped, the Table 1 ROA study's 14 sweeps at its 20 000-step line took 23.1 → 18.2 s from an
    empty compilation cache, 16.2 → 13.8 s on a rerun (docs/performance.md). The ``[rays]``
    bisection, which sweeps, runs before the write, on the calling thread. A run's ``wall_time_s``
    then includes the previous run's write, which shares the cores with it.

    Args:
        jobs: an iterable of ``(config, out_dir)``; each folder is checked before its sweep.
        progress, workers: as :func:`run_config`'s.

    Yields:
        Each run's summary, in order, once its files are written: run i's after run i + 1 has swept
        (the last after its write). Every run that swept is written, also when the caller stops
        early. A write error is raised at its run's turn; a sweep error after the pending writes end
        (a failed one named in a note).
    """
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as ex:
        queued = []  # writes submitted and not yet yielded, oldest first: at most two
        try:
            for cfg, out_dir in jobs:
                out = prepare_out_dir(out_dir)
                inputs = build_inputs(cfg)
                res, summary = run_inputs(cfg, inputs[3], inputs[4], out, progress=progress, workers=workers)
                queued.append(ex.submit(write_outputs, cfg, out, inputs, res, with_rays(cfg, inputs, summary)))
                if len(queued) == 2:
                    yield queued.pop(0).result()
            while queued:
                yield queued.pop(0).result()
        except Exception as exc:
            for w in queued:  # waits for them: a write is never left half done
                if w.exception() is not None:
                    exc.add_note(f"writing a run's files failed too: {w.exception()}")
            raise


def with_rays(cfg: dict, inputs, summary: dict) -> dict:
    """``summary`` with the ``[rays]`` bisection of ``cfg`` (:func:`~lbcs_jax.sweep.roa_radius` per
    direction) added as ``summary["rays"]``, if ``cfg`` has ``[rays]`` and ``summary`` has none yet."""
    if "rays" not in cfg or "rays" in summary:
        return summary
    sc, base = inputs[0], inputs[1]
    r = cfg["rays"]
    ang = np.linspace(0, 2 * np.pi, r["directions"], endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rr = roa_radius(
        base, sc.params, r["coords"], dirs, r["r_max"], cfg["t1"], settings=cfg["settings"], n_bisect=r["n_bisect"]
    )
    return dict(summary, rays={k: np.asarray(v).tolist() for k, v in rr.items()})


def write_outputs(cfg: dict, out: Path, inputs, res, summary: dict) -> dict:
    """Write a complete sweep's files into the folder ``out``: samples.npz (inputs, sampled values,
    every per-sample parameter and row), samples.csv (the rows and initial states), the ``[rays]``
    bisection (added to ``summary`` unless :func:`with_rays` did), summary.json, summary.csv and
    figures; return ``summary``.

    Args:
        cfg: the validated config.
        out: an existing, writable folder.
        inputs: :func:`build_inputs` of ``cfg``.
        res: the rows of every sample (:class:`~lbcs_jax.SweepResult`).
        summary: :func:`sweep_summary` of ``res``.
    """
    _, _, vals, x0s, pb = inputs
    leaves = jax.tree_util.tree_leaves_with_path(pb)
    atomic_savez(
        out / "samples.npz",
        x0s=x0s,
        sampled_values=vals,
        sampled_coords=np.asarray(cfg["sampler"]["coords"]),
        label=np.asarray(res.label, dtype=str),
        **res._asdict(),
        **{"param." + jax.tree_util.keystr(k).replace("'", "").strip("."): np.asarray(v) for k, v in leaves},
    )
    res.to_csv(out / "samples.csv", x0s=x0s)  # the same rows as a flat table, for a spreadsheet or pandas
    summary.update(with_rays(cfg, inputs, summary))
    write_json(out / "summary.json", summary)
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(["key", "value"])
    for k in (
        "n",
        "n_resolved",
        "n_unresolved",
        "n_attracted",
        "roa_fraction",
        "ci_low",
        "ci_high",
        "wall_time_s",
        "samples_per_s",
    ):
        w.writerow([k, summary[k]])
    for name in OUTCOMES:
        w.writerow([f"count.{name}", summary["counts"][name]])
    for q, a in summary["questions"].items():
        if isinstance(a, dict):
            for k, v in a.items():
                w.writerow([f"{q}.{k}", v])
    atomic_write_text(out / "summary.csv", buf.getvalue())
    from .plotting import plot_sweep

    for name, fig in plot_sweep(res, vals, cfg["sampler"]["coords"], summary).items():
        fig.savefig(out / f"{name}.png", dpi=110)
    return summary
