"""``lbcs sweep CONFIG.toml``: a strict TOML schema, the run, and its files.

Every key is checked: an unknown key or a bad value is a ``ValueError`` naming the key.
See ``studies/configs/*.toml`` for examples and the README for the schema.
"""

import csv
import json
import time
import tomllib
from pathlib import Path

import jax
import numpy as np

from .params import STATE_NAMES, make_params, scenario
from .simulate import OUTCOMES, SOLVERS, Settings, _check_settings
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
}
_SAMPLER = {"kind", "coords", "low", "high", "num", "relative_to_target"}
_RAYS = {"directions", "r_max", "n_bisect", "coords"}
_PARAM_KEYS = set(make_params.__kwdefaults__)


def _need(cond, key, msg):
    if not cond:
        raise ValueError(f"config key {key!r}: {msg}")


def _unknown(section: dict, allowed: set, where: str):
    bad = sorted(set(section) - allowed)
    if bad:
        raise ValueError(
            f"unknown config key(s) {', '.join(repr(f'{where}{k}') for k in bad)}; allowed: {sorted(allowed)}"
        )


def load_config(path) -> dict:
    """Parse and validate a sweep config; return a normalised dict."""
    with open(path, "rb") as f:
        cfg = tomllib.load(f)
    return validate_config(cfg)


def validate_sampler(smp: dict) -> dict:
    """Check a ``[sampler]`` table (kind, coords, low, high, num, relative_to_target)."""
    _unknown(smp, _SAMPLER, "sampler.")
    kind = smp.get("kind", "uniform")
    _need(kind in ("uniform", "lhs", "gaussian", "grid"), "sampler.kind", "must be uniform, lhs, gaussian or grid")
    coords = smp.get("coords")
    _need(isinstance(coords, list) and coords, "sampler.coords", "must be a non-empty list of state names")
    for c in coords:
        _need(c in STATE_NAMES, "sampler.coords", f"unknown state name {c!r}; valid: {STATE_NAMES}")
    low, high = smp.get("low"), smp.get("high")
    _need(isinstance(low, list) and len(low) == len(coords), "sampler.low", "must list one value per coordinate")
    _need(isinstance(high, list) and len(high) == len(coords), "sampler.high", "must list one value per coordinate")
    for key, vals in (("sampler.low", low), ("sampler.high", high)):
        _need(all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals), key, "must be numbers")
    _need(all(h > lo for lo, h in zip(low, high, strict=True)), "sampler.high", "empty sampler box: need high > low")
    out = {
        "kind": kind,
        "coords": coords,
        "low": [float(v) for v in low],
        "high": [float(v) for v in high],
        "relative_to_target": bool(smp.get("relative_to_target", True)),
    }
    if kind == "grid":
        num = smp.get("num")
        _need(len(coords) == 2, "sampler.coords", "a grid sampler takes exactly two coordinates")
        _need(
            isinstance(num, list) and len(num) == 2 and all(isinstance(k, int) and k > 1 for k in num),
            "sampler.num",
            "must be two integers > 1",
        )
        out["num"] = num
    return out


def validate_start_tables(cfg: dict) -> tuple[dict, dict]:
    """The ``[state]`` and (required) ``[sampler]`` tables, shared by ``lbcs sweep`` and ``lbcs tune``."""
    state = cfg.get("state", {})
    _unknown(state, set(STATE_NAMES), "state.")
    smp = cfg.get("sampler")
    _need(isinstance(smp, dict), "sampler", "a [sampler] table is required")
    return {k: float(v) for k, v in state.items()}, validate_sampler(smp)


def validate_config(cfg: dict) -> dict:
    _unknown(cfg, _TOP, "")
    out = {
        "scenario": cfg.get("scenario", 1),
        "t1": float(cfg.get("t1", 60.0)),
        "n": cfg.get("n", 64),
        "seed": cfg.get("seed", 0),
        "chunk_size": cfg.get("chunk_size", 256),
        "lanes": cfg.get("lanes", 16),
        "verify": cfg.get("verify", False),
    }
    _need(out["scenario"] in (1, 2), "scenario", "must be 1 or 2")
    _need(out["t1"] > 0, "t1", "must be > 0")
    _need(isinstance(out["n"], int) and out["n"] > 0, "n", "must be a positive integer")
    _need(isinstance(out["seed"], int), "seed", "must be an integer")
    _need(isinstance(out["chunk_size"], int) and out["chunk_size"] > 0, "chunk_size", "must be a positive integer")
    _need(
        isinstance(out["lanes"], int) and not isinstance(out["lanes"], bool) and out["lanes"] > 0,
        "lanes",
        "must be a positive integer",
    )
    _need(isinstance(out["verify"], bool), "verify", "must be true or false")

    out["state"], out["sampler"] = validate_start_tables(cfg)
    coords = out["sampler"]["coords"]
    if out["sampler"]["kind"] == "grid":
        out["n"] = out["sampler"]["num"][0] * out["sampler"]["num"][1]

    params = cfg.get("params", {})
    _unknown(params, _PARAM_KEYS, "params.")
    out["params"] = params
    gains = cfg.get("gains", {})
    for k, v in gains.items():
        _need(
            isinstance(v, list) and len(v) == 2 and 0 < v[0] < v[1],
            f"gains.{k}",
            "must be [low, high] with 0 < low < high",
        )
    out["gains"] = gains

    st = cfg.get("settings", {})
    _unknown(st, set(Settings._fields), "settings.")
    if "solver" in st:
        _need(st["solver"] in SOLVERS, "settings.solver", f"must be one of {sorted(SOLVERS)}")
    out["settings"] = Settings()._replace(**st)
    try:
        _check_settings(out["settings"])
    except ValueError as exc:
        raise ValueError(f"config key 'settings': {exc}") from exc

    rays = cfg.get("rays")
    if rays is not None:
        _unknown(rays, _RAYS, "rays.")
        rc = rays.get("coords", coords[:2])
        for c in rc:
            _need(c in STATE_NAMES, "rays.coords", f"unknown state name {c!r}")
        _need(len(rc) == 2, "rays.coords", "rays are drawn in a plane: give two coordinates")
        _need(
            isinstance(rays.get("directions", 8), int) and rays.get("directions", 8) > 0,
            "rays.directions",
            "must be > 0",
        )
        _need(float(rays.get("r_max", 1.0)) > 0, "rays.r_max", "must be > 0")
        out["rays"] = {
            "coords": rc,
            "directions": rays.get("directions", 8),
            "r_max": float(rays.get("r_max", 1.0)),
            "n_bisect": int(rays.get("n_bisect", 6)),
        }
    # Build everything once so that bad values fail now, with the key named.
    try:
        scenario(out["scenario"], **params)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"config key 'params': {exc}") from exc
    return out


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
        vals = sample_box(key, n, sampler["low"], sampler["high"], sampler["kind"])
    return base, vals, place(base, sampler["coords"], vals, params, sampler["relative_to_target"])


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


def run_config(cfg: dict, out_dir, progress: bool = True, max_chunks=None, workers: int | None = None) -> dict:
    """Run a validated config; write samples.npz, summary.json, summary.csv and figures."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc, base, vals, x0s, pb = build_inputs(cfg)
    t = time.perf_counter()
    res = sweep(
        x0s,
        pb,
        cfg["t1"],
        cfg["settings"],
        verify=cfg["verify"],
        chunk_size=cfg["chunk_size"],
        lanes=cfg["lanes"],
        out_dir=out,
        progress=progress,
        max_chunks=max_chunks,
        workers=workers,
    )
    wall = time.perf_counter() - t
    complete = len(res.outcome) == len(x0s)
    summary = roa_summary(res, t1=cfg["t1"])
    summary.update(
        complete=complete,
        wall_time_s=wall,
        samples_per_s=len(res.outcome) / wall if wall > 0 else None,
        t1=cfg["t1"],
        scenario=cfg["scenario"],
        settings=cfg["settings"]._asdict(),
        devices=[str(d) for d in jax.local_devices()],
    )
    if not complete:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary
    leaves = jax.tree_util.tree_leaves_with_path(pb)
    np.savez(
        out / "samples.npz",
        x0s=x0s,
        sampled_values=vals,
        sampled_coords=np.asarray(cfg["sampler"]["coords"]),
        label=np.asarray(res.label, dtype=str),
        **res._asdict(),
        **{"param." + jax.tree_util.keystr(k).replace("'", "").strip("."): np.asarray(v) for k, v in leaves},
    )
    if "rays" in cfg:
        r = cfg["rays"]
        ang = np.linspace(0, 2 * np.pi, r["directions"], endpoint=False)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        rr = roa_radius(base, sc.params, r["coords"], dirs, r["r_max"], cfg["t1"], cfg["settings"], r["n_bisect"])
        summary["rays"] = {k: np.asarray(v).tolist() for k, v in rr.items()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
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
    from .plotting import plot_sweep

    for name, fig in plot_sweep(res, vals, cfg["sampler"]["coords"], summary).items():
        fig.savefig(out / f"{name}.png", dpi=110)
    return summary
