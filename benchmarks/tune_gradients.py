"""Cost of one gradient of the tuning loss: forward mode (default) vs reverse mode.

    python benchmarks/tune_gradients.py [--n 4] [--t1 15]

Each mode runs in its own process (peak RSS is per process): compile time, time per gradient
(mean of 3 after compiling), the same for one loss evaluation without gradient, peak resident
memory, whether the gradient is finite, and its largest relative difference from forward mode.
"""

import argparse
import json
import resource
import subprocess
import sys
import time


def one(mode: str, n: int, t1: float) -> dict:
    import jax.numpy as jnp
    import numpy as np

    import lbcs_jax as lb
    from lbcs_jax.tune import DEFAULT_WEIGHTS, TUNE_SETTINGS, eval_batch, loss_and_grad_jit, pack_gains

    p = lb.scenario(1, delta=(1000.0, 1000.0, 1000.0, 2.0, 1.0, 5.0)).params
    rng = np.random.default_rng(0)
    x0s = np.zeros((n, 12))
    x0s[:, :3] = np.asarray(p.target.tau) + rng.uniform(-1, 1, (n, 3))
    x0s[:, 3:6] = rng.uniform(-0.3, 0.3, (n, 3))
    th, x = pack_gains(p), jnp.asarray(x0s)
    t = time.perf_counter()
    r, g = loss_and_grad_jit(th, x, p, t1, settings=TUNE_SETTINGS, gradient=mode)
    g.block_until_ready()
    first = time.perf_counter() - t
    times = []
    for _ in range(3):
        t = time.perf_counter()
        r, g = loss_and_grad_jit(th, x, p, t1, settings=TUNE_SETTINGS, gradient=mode)
        g.block_until_ready()
        times.append(time.perf_counter() - t)
    s = TUNE_SETTINGS
    eval_batch(th, x, p, t1, s, DEFAULT_WEIGHTS, ("delta",)).loss.block_until_ready()
    t = time.perf_counter()
    for _ in range(3):
        eval_batch(th, x, p, t1, s, DEFAULT_WEIGHTS, ("delta",)).loss.block_until_ready()
    per_loss = (time.perf_counter() - t) / 3
    return {
        "mode": mode,
        "per_loss_s": per_loss,
        "n": n,
        "t1": t1,
        "compile_and_first_s": first,
        "per_gradient_s": float(np.mean(times)),
        "mean_steps": float(np.mean(np.asarray(r.num_steps))),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "grad": np.asarray(g).tolist(),
        "finite": bool(np.all(np.isfinite(np.asarray(g)))),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--t1", type=float, default=15.0)
    ap.add_argument("--mode", choices=("forward", "reverse"), default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.mode:
        print(json.dumps(one(args.mode, args.n, args.t1)))
        return
    rows = []
    for mode in ("forward", "reverse"):
        cmd = [sys.executable, __file__, "--mode", mode, "--n", str(args.n), "--t1", str(args.t1)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    import numpy as np

    g0 = np.asarray(rows[0]["grad"], float)
    for r in rows:
        r["max_rel_diff_vs_forward"] = float(np.max(np.abs(np.asarray(r["grad"], float) - g0)) / np.max(np.abs(g0)))
    print(f"{'mode':8s} {'compile+1st s':>13s} {'s/gradient':>10s} {'s/loss':>7s} {'steps':>6s} {'peak MB':>8s} finite")
    for r in rows:
        print(
            f"{r['mode']:8s} {r['compile_and_first_s']:13.1f} {r['per_gradient_s']:10.2f} {r['per_loss_s']:7.2f} "
            f"{r['mean_steps']:6.0f} {r['peak_rss_mb']:8.0f} {r['finite']} (rel. diff vs forward "
            f"{r['max_rel_diff_vs_forward']:.1e})"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
