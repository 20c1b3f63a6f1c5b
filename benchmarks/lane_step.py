"""A/B of the lanes' explicit step: `lanes.unrolled_erk_step` against diffrax's own `solver.step`.

    python benchmarks/lane_step.py [--n 300] [--lanes 16] [--repeats 3] [--json OUT]

Both run `lbcs_jax.lanes.lane_solve` on the benign workload of benchmarks/throughput.py (vertical starts
within 1 m, δ3 = 100, 10 s, rtol 1e-8, atol 1e-10), in one process on one thread, alternating, best
of ``--repeats``: the two differ only in ``unrolled``, so machine drift affects both alike. Also
reports the largest difference in the final states and whether the labels agree (the steps are the
same method up to rounding, so the step sequences and end states differ at the tolerance level).
"""

import os

# One thread for both, set before jax starts (throughput.py's rates use every core instead).
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from throughput import workload  # noqa: E402

import lbcs_jax as lb  # noqa: E402
from lbcs_jax.sweep import broadcast_params


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--lanes", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solvers", nargs="*", default=["dopri8", "tsit5"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    params, x0s, t1 = workload("benign", args.n)
    pb = broadcast_params(params, args.n)
    solve = jax.jit(lb.lanes.lane_solve, static_argnames=("settings", "lanes", "unrolled"))
    report = {"n": args.n, "lanes": args.lanes, "repeats": args.repeats, "solvers": {}}
    for name in args.solvers:
        s = lb.Settings(solver=name, rtol=1e-8, atol=1e-10, n_save=11, max_steps=500_000)
        runs = {u: jax.block_until_ready(solve(x0s, pb, t1, s, lanes=args.lanes, unrolled=u)) for u in (False, True)}
        best = dict.fromkeys(runs, float("inf"))
        for _ in range(args.repeats):
            for u in runs:
                t = time.perf_counter()
                jax.block_until_ready(solve(x0s, pb, t1, s, lanes=args.lanes, unrolled=u))
                best[u] = min(best[u], time.perf_counter() - t)
        a, b = runs[False], runs[True]
        row = {
            "diffrax_step_traj_per_s": args.n / best[False],
            "unrolled_traj_per_s": args.n / best[True],
            "speedup": best[False] / best[True],
            "steps_per_traj": [float(np.mean(a.num_steps)), float(np.mean(b.num_steps))],
            "labels_agree": bool(np.array_equal(a.outcome, b.outcome)),
            "max_abs_x_end_diff": float(np.max(np.abs(np.asarray(a.x_end) - np.asarray(b.x_end)))),
        }
        report["solvers"][name] = row
        print(
            f"{name}: diffrax step {row['diffrax_step_traj_per_s']:.1f} traj/s, unrolled "
            f"{row['unrolled_traj_per_s']:.1f} traj/s: ×{row['speedup']:.2f} (one thread, {args.n} starts, "
            f"{args.lanes} lanes); labels agree: {row['labels_agree']}, max |Δx_end| {row['max_abs_x_end_diff']:.1e}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return report


if __name__ == "__main__":
    main()
