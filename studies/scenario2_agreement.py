"""Scenario 2 over 0–300 s by independent integrations: how far apart are they (issue 19)?

Runs scenario 2 (barrier coordinates, the full closed loop: the mirror model declines its lateral
passage) once per (solver, rtol) with atol = rtol / 100, saves each trajectory to ``OUT/run_*.npz``
and writes ``OUT/agreement.json``: per run the label, steps, wall time and crossing times; per pair of
runs the largest position difference over windows of the horizon (before the first crossing, between
crossings, after the last one).

    python studies/scenario2_agreement.py --out out_s2            # 3 runs, ≈ 20 min on one core
    python studies/scenario2_agreement.py --out out_s2 --t1 5 --runs sundman_dp5:1e-6 sundman_dp8:1e-6
"""

import argparse
import itertools
import json
import time
from pathlib import Path

import jax
import numpy as np

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.store import atomic_savez, write_json

DEFAULT_RUNS = ("sundman_dp5:1e-8", "sundman_dp5:1e-9", "sundman_dp8:1e-8")


def run_one(solver: str, rtol: float, *, t1: float, n_save: int, max_steps: int) -> dict:
    """One integration of scenario 2; returns its saved series (NumPy) and counters."""
    sc = lb.scenario(2, t1=t1)
    t = time.perf_counter()
    tr = lb.simulate(
        sc.x0,
        sc.params,
        sc.t1,
        solver=solver,
        rtol=rtol,
        atol=rtol / 100,
        n_save=n_save,
        max_steps=max_steps,
        lateral="full",
        settings=lb.Settings(),
    )
    jax.block_until_ready(tr)
    wall = time.perf_counter() - t
    pos = np.asarray(tr.xs)[:, 0:3] - np.asarray(sc.params.target.tau)
    return {
        "solver": solver,
        "rtol": rtol,
        "label": tr.label,
        "steps": int(tr.num_steps),
        "wall_s": wall,
        "ts": np.asarray(tr.ts),
        "valid": np.asarray(tr.valid),
        "e": pos,
        "L": np.asarray(tr.L),
    }


def crossings(r: dict, *, radius: float = 0.1) -> list[float]:
    """Saved times where the distance to the target has a local minimum below ``radius`` (s)."""
    d = np.linalg.norm(r["e"], axis=1)
    d = np.where(r["valid"], d, np.inf)
    k = [i for i in range(1, len(d) - 1) if d[i] < radius and d[i] <= d[i - 1] and d[i] < d[i + 1]]
    return [float(r["ts"][i]) for i in k]


def windows(t_cross: list[float], t1: float) -> list[tuple[float, float]]:
    """[0, first crossing − 1 s], the spans between crossings (±1 s), and [last + 1 s, t1]."""
    edges = [0.0] + [x for c in t_cross for x in (c - 1.0, c + 1.0)] + [t1]
    return [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b > a]


def compare(a: dict, b: dict, wins) -> list[dict]:
    """Largest |Δe| (m) per window where both runs are valid."""
    both = a["valid"] & b["valid"]
    diff = np.linalg.norm(a["e"] - b["e"], axis=1)
    rows = []
    for lo, hi in wins:
        m = both & (a["ts"] >= lo) & (a["ts"] <= hi)
        rows.append({"from": lo, "to": hi, "max_dpos": float(diff[m].max()) if m.any() else None})
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--t1", type=float, default=300.0)
    ap.add_argument("--n-save", type=int, default=3001)
    ap.add_argument("--max-steps", type=int, default=60_000_000)
    ap.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="SOLVER:RTOL (atol = rtol/100)")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    args.out.mkdir(parents=True, exist_ok=True)
    runs = []
    for spec in args.runs:
        solver, rtol = spec.split(":")
        r = run_one(solver, float(rtol), t1=args.t1, n_save=args.n_save, max_steps=args.max_steps)
        name = f"run_{solver}_{rtol}"
        atomic_savez(args.out / f"{name}.npz", **{k: r[k] for k in ("ts", "valid", "e", "L")})
        r["crossings"] = crossings(r)
        print(f"{name}: {r['label']}, {r['steps']} steps, {r['wall_s']:.0f} s, crossings {r['crossings']}", flush=True)
        runs.append(r)
    wins = windows(runs[0]["crossings"], args.t1)
    pairs = [
        {"a": f"{a['solver']}:{a['rtol']:g}", "b": f"{b['solver']}:{b['rtol']:g}", "windows": compare(a, b, wins)}
        for a, b in itertools.combinations(runs, 2)
    ]
    keep = ("solver", "rtol", "label", "steps", "wall_s", "crossings")
    summary = {"t1": args.t1, "runs": [{k: r[k] for k in keep} for r in runs], "pairs": pairs}
    write_json(args.out / "agreement.json", summary)
    print(json.dumps(pairs, indent=1))
    return summary


if __name__ == "__main__":
    main()
