"""Side by side: the crossing solver in persistent lanes against one sample a chunk (the engine before
them), on the Table 1 ROA config.

    python benchmarks/roa_lanes.py [--n 32] [--t1 60] [--verify] [--lanes 2 4 8] [--json OUT]

`lb.sweep` of the first ``--n`` samples of `studies/configs/roa_table1.toml` (its settings, seed and
sampler) over ``--t1`` s, in one process, each variant compiled first by a call on a 0.2 s horizon:
one sample a chunk with ``lanes=None`` (a vmapped `simulate_batchable`: what the config ran before),
then chunks of n/2 (one per core on this 2-core machine) with each of ``--lanes`` persistent lanes
(`lbcs_jax.crossing_lanes`). Default workers (both cores). Reports the wall time of each (compilation
excluded), samples/s, the steps, and whether every variant gives the same answers to the questions
(reaches, certified trapped, settled, cannot settle: `roa_summary(...)["questions"]`). The rows differ
by rounding (vectorised arithmetic), which in the relay moves the phase and the step counts (2.3 % in
all over the config's 60 s).
"""

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

import lbcs_jax as lb
from lbcs_jax.sweep import roa_summary
from lbcs_jax.sweep_config import build_inputs, read_toml, validate_config

CONFIG = Path(__file__).resolve().parents[1] / "studies" / "configs" / "roa_table1.toml"


def _answers(res, t1):
    q = roa_summary(res, t1=t1)["questions"]
    return {k: [v["n_yes"], v["n_no"], v["n_unresolved"]] for k, v in q.items() if isinstance(v, dict)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--t1", type=float, default=60.0)
    ap.add_argument("--verify", action="store_true", help="verify every sample, as the config does")
    ap.add_argument("--lanes", type=int, nargs="*", default=[2, 4, 8])
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    cfg = validate_config(read_toml(CONFIG))
    _, _, _, x0s, pb = build_inputs(cfg)
    x0s = np.asarray(x0s)[: args.n]
    pb = jax.tree_util.tree_map(lambda a: a[: args.n], pb)
    half = max(1, -(-args.n // 2))
    variants = [("one sample a chunk (before)", 1, None)] + [
        (f"chunks of {half}, {k} lanes", half, k) for k in args.lanes
    ]
    report = {"n": args.n, "t1": args.t1, "verify": args.verify, "settings": cfg["settings"]._asdict(), "rows": []}
    for name, chunk, lanes in variants:
        kw = dict(settings=cfg["settings"], verify=args.verify, chunk_size=chunk, lanes=lanes, progress=False)
        t = time.perf_counter()
        lb.sweep(x0s, pb, 0.2, **kw)
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        res = lb.sweep(x0s, pb, args.t1, **kw)
        wall = time.perf_counter() - t
        row = {
            "variant": name,
            "chunk_size": chunk,
            "lanes": lanes,
            "wall_s": wall,
            "first_call_s": compile_s,
            "samples_per_s": args.n / wall,
            "steps": int(np.sum(res.num_steps)),
            "answers": _answers(res, args.t1),
        }
        report["rows"].append(row)
        print(f"{name}: {wall:.1f} s ({args.n / wall:.3f} samples/s), {row['steps']} steps", flush=True)
    base = report["rows"][0]
    for row in report["rows"]:
        row["speedup"] = base["wall_s"] / row["wall_s"]
        row["same_answers"] = row["answers"] == base["answers"]
    print(markdown_table(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return report


def markdown_table(report) -> str:
    """The report as a markdown table (one row per variant)."""
    lines = [
        "| variant | wall s | samples/s | speedup | steps | same answers |",
        "|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['variant']} | {r['wall_s']:.1f} | {r['samples_per_s']:.3f} | {r['speedup']:.2f}× | "
            f"{r['steps']} | {'yes' if r['same_answers'] else 'no'} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
