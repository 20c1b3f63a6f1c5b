"""Side by side: a small sweep in one chunk (what the default of 256 samples a chunk gave every sweep
of up to 256 before `sweep.default_chunk_size`) against the default chunks now (one per worker on
this 2-core machine), through the `lb.sweep` API.

    python benchmarks/default_chunks.py [--n 128] [--roa-n 32] [--roa-t1 10] [--json OUT]

Two workloads: ``--n`` benign starts of `benchmarks/throughput.py` (10 s, rtol 1e-8, atol 1e-10) with
Dopri8 and with the default crossing solver, and the first ``--roa-n`` samples of the Table 1 ROA
config (`studies/configs/roa_table1.toml`, its settings, unverified, whatever its own chunk size) to
``--roa-t1`` s. Each variant is compiled
by a call on a short horizon first; the benign rows are the best of 2 runs. Prints wall times and
whether the two give the same labels and steps.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import lbcs_jax as lb
from lbcs_jax.sweep import default_chunk_size, default_workers
from lbcs_jax.sweep_config import build_inputs, read_toml, validate_config

sys.path.insert(0, str(Path(__file__).resolve().parent))
import throughput  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "studies" / "configs" / "roa_table1.toml"


def _timed(x0s, params, t1, settings, chunk, reps):
    kw = dict(settings=settings, chunk_size=chunk, progress=False)
    lb.sweep(x0s, params, min(t1, 0.01), **kw)  # compile
    best, res = float("inf"), None
    for _ in range(reps):
        t = time.perf_counter()
        res = lb.sweep(x0s, params, t1, **kw)
        best = min(best, time.perf_counter() - t)
    return best, res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--roa-n", type=int, default=32)
    ap.add_argument("--roa-t1", type=float, default=10.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    p, x0s, t1 = throughput.workload("benign", args.n)
    cases = [
        (f"benign {s}, n = {args.n}", x0s, p, t1, lb.Settings(solver=s, rtol=1e-8, atol=1e-10), 2)
        for s in ("dopri8", "sundman_dp5")
    ]
    cfg = validate_config(read_toml(CONFIG))
    _, _, _, rx, rp = build_inputs(cfg)
    rx = np.asarray(rx)[: args.roa_n]
    rp = jax.tree_util.tree_map(lambda a: a[: args.roa_n], rp)
    cases.append((f"Table 1 ROA config, n = {args.roa_n}, {args.roa_t1:g} s", rx, rp, args.roa_t1, cfg["settings"], 1))
    rows = []
    for name, xs, ps, h, s, reps in cases:
        n = len(xs)
        auto = default_chunk_size(n, default_workers(), multiple=16)  # sweep's default lanes
        one, r1 = _timed(xs, ps, h, s, n, reps)
        now, r2 = _timed(xs, ps, h, s, auto, reps)
        same = list(r1.label) == list(r2.label) and np.array_equal(r1.num_steps, r2.num_steps)
        rows.append(dict(workload=name, one_chunk_s=one, default_s=now, chunk=auto, speedup=one / now, same=same))
        print(f"{name}: one chunk {one:.2f} s, chunks of {auto} {now:.2f} s ({one / now:.2f}x), same rows: {same}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
