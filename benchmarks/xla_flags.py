"""Does any XLA:CPU compiler flag make the lane engine faster without changing its results?

    python benchmarks/xla_flags.py [--quick] [--rounds 3] [--n 300] [--stiff-n 200] [--flags NAME ...]
                                   [--json benchmarks/xla_flags.json]

Each flag setting (:data:`SETTINGS`) runs in its own fresh ``python`` process with ``XLA_FLAGS`` set
(plus ``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``, one thread, as
benchmarks/lane_step.py). The processes are interleaved: every round runs every setting once, in an
order rotated by one each round, so that machine drift falls on all settings alike. A process
measures

1. the closed loop's RHS, ns per lane (``rhs_seconds_per_lane`` of benchmarks/throughput.py,
   barrier coordinates, 16 and 64 lanes, best of 3);
2. ``lanes.lane_solve`` (16 lanes, unrolled step) on the benign workload with Dopri8 and Tsit5
   (rtol 1e-8, atol 1e-10, as lane_step.py) and on the stiff one with Kvaerno5 (its tuned step control),
   best of ``--repeats`` after a compiling run, in traj/s;
3. the results: labels, step counts and final states (``x_end``, ``ys``) and the RHS values,
   saved to .npy and compared with the first default-flag process (bitwise, else the largest
   relative difference; "same" means labels and step counts equal and every state within 1e-12
   relative).

The JSON gives, per setting, the median and range over the rounds of each rate, the speedup
against the default process of the same round (median and range of the per-round ratios) and the
agreement check. ``--quick``: 2 rounds, 120 benign / 100 stiff starts, a few settings.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"

# name -> (XLA flags, note). Defaults are those this jaxlib prints for a bad flag value
# (XLA_FLAGS=--xla_cpu_use_thunk_runtime=zz python -c "import jax; jax.devices()").
SETTINGS = {
    "default": ("", "this jaxlib's defaults"),
    "legacy_emitters": ("--xla_cpu_use_fusion_emitters=false", "default true"),
    "vector_width_512": ("--xla_cpu_prefer_vector_width=512", "default 256; the CPU has AVX-512"),
    "vector_width_128": ("--xla_cpu_prefer_vector_width=128", "default 256"),
    "max_isa_avx2": ("--xla_cpu_max_isa=AVX2", "default: the host's (AVX-512 here)"),
    "opt_fast_runtime": ("--xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_RUNTIME", "default CPU_OPT_PRESET_DEFAULT"),
    "no_xnnpack": ("--xla_cpu_use_xnnpack=false", "default true"),
    "no_fast_min_max": ("--xla_cpu_enable_fast_min_max=false", "default true (NaN-propagating min/max when false)"),
    "no_platform_math": ("--xla_cpu_enable_platform_dependent_math=false", "default true"),
    "tiling_propagation": ("--xla_cpu_experimental_enable_tiling_propagation=true", "default false"),
    "sched_concurrency": (
        "--xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_CONCURRENCY_OPTIMIZED",
        "default CPU_SCHEDULER_TYPE_DEFAULT",
    ),
    "fast_math_UNSAFE": (
        "--xla_cpu_enable_fast_math=true",
        "UNSAFE for this tool (relies on inf/NaN, exact comparisons); honor_nans/infs/division/functions stay true",
    ),
    "fast_math_all_UNSAFE": (
        "--xla_cpu_enable_fast_math=true --xla_cpu_fast_math_honor_nans=false --xla_cpu_fast_math_honor_infs=false"
        " --xla_cpu_fast_math_honor_division=false --xla_cpu_fast_math_honor_functions=false",
        "UNSAFE: full fast math",
    ),
}
QUICK_SETTINGS = ["default", "legacy_emitters", "vector_width_512", "fast_math_UNSAFE"]
RTOL_SAME = 1e-12


# --------------------------------------------------------------------------------------- worker
def worker(args):
    """One fresh process: measure this process's XLA_FLAGS, save the results under args.out."""
    sys.path.insert(0, HERE)
    import jax
    import numpy as np
    from throughput import rhs_seconds_per_lane, workload

    import lbcs_jax as lb
    from lbcs_jax.simulate import STIFF_STEP_CONTROL
    from lbcs_jax.sweep import broadcast_params

    t_start = time.perf_counter()
    rec = {"xla_flags": os.environ.get("XLA_FLAGS", ""), "rhs_ns_per_lane": {}, "solvers": {}}
    params, _, _ = workload("benign", 1)
    rec["rhs_cpu_ns_per_lane"] = {}
    for lanes in (16, 64):
        rec["rhs_ns_per_lane"][str(lanes)] = 1e9 * rhs_seconds_per_lane(params, "barrier", lanes)
        # CPU time (best of 5): other jobs on the machine inflate it much less than wall time
        cpu = rhs_seconds_per_lane(params, "barrier", lanes, clock=time.process_time, repeats=5)
        rec["rhs_cpu_ns_per_lane"][str(lanes)] = 1e9 * cpu
    # The RHS values themselves (64 lanes, spread over the box), for the agreement check.
    form = lb.formulation.FORMULATIONS["barrier"]
    pb = broadcast_params(params, 64)
    x0 = jax.numpy.zeros((64, 12)).at[:, 0:3].set(params.target.tau).at[:, 2].add(jax.numpy.linspace(-0.9, 0.9, 64))
    y = jax.vmap(form.to_internal)(x0, pb)
    np.save(os.path.join(args.out, "rhs.npy"), np.asarray(jax.jit(jax.vmap(form.vector_field))(y, pb)))

    solve = jax.jit(lb.lanes.lane_solve, static_argnames=("settings", "lanes", "unrolled"))
    cases = [("dopri8", "benign", args.n, {}), ("tsit5", "benign", args.n, {})]
    if args.stiff_n > 0:
        cases.append(("kvaerno5", "stiff", args.stiff_n, dict(STIFF_STEP_CONTROL)))
    for solver, wl, n, extra in cases:
        p, x0s, t1 = workload(wl, n)
        pbn = broadcast_params(p, n)
        s = lb.Settings(
            formulation="barrier", solver=solver, rtol=1e-8, atol=1e-10, n_save=11, max_steps=500_000, **extra
        )
        t = time.perf_counter()
        res = jax.block_until_ready(solve(x0s, pbn, t1, s, lanes=args.lanes, unrolled=True))
        first_s = time.perf_counter() - t
        walls, cpus = [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(solve(x0s, pbn, t1, s, lanes=args.lanes, unrolled=True))
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        for k in ("x_end", "ys", "outcome", "num_steps"):
            np.save(os.path.join(args.out, f"{solver}_{k}.npy"), np.asarray(getattr(res, k)))
        rec["solvers"][solver] = {
            "workload": wl,
            "n": n,
            "compile_and_first_run_s": first_s,
            "walls_s": walls,
            "traj_per_s": n / min(walls),
            "cpu_s": cpus,
            "traj_per_cpu_s": n / min(cpus),
            "steps_per_traj": float(np.mean(res.num_steps)),
        }
    rec["process_s"] = time.perf_counter() - t_start
    with open(os.path.join(args.out, "rec.json"), "w") as f:
        json.dump(rec, f)


# --------------------------------------------------------------------------------------- parent
def compare(ref_dir, dir_):
    """Agreement of one process's saved results with the reference process's."""
    import numpy as np

    out = {}
    for name in sorted(os.listdir(ref_dir)):
        if not name.endswith(".npy"):
            continue
        a, b = np.load(os.path.join(ref_dir, name)), np.load(os.path.join(dir_, name))
        key = name[:-4]
        if a.dtype.kind in "iub":
            out[key] = {"equal": bool(np.array_equal(a, b)), "n_differ": int(np.sum(a != b))}
            continue
        bitwise = bool(np.array_equal(a, b, equal_nan=True))
        fin = np.isfinite(a) & np.isfinite(b)
        same_nan = bool(np.array_equal(np.isfinite(a), np.isfinite(b)))
        d = np.abs(a - b)[fin]
        rel = (d / np.maximum(np.abs(a[fin]), 1e-300)) if d.size else d
        scale = np.maximum(np.abs(a[fin]), 1.0) if d.size else d  # relative, with an absolute floor at |x| < 1
        out[key] = {
            "bitwise": bitwise,
            "finite_pattern_equal": same_nan,
            "max_abs_diff": float(d.max()) if d.size else 0.0,
            "max_rel_diff": float(rel.max()) if d.size else 0.0,
            "max_diff_rel_floor1": float((d / scale).max()) if d.size else 0.0,
        }
    labels_ok = all(v["equal"] for k, v in out.items() if "equal" in v)
    floats_ok = all(
        v["finite_pattern_equal"] and v["max_diff_rel_floor1"] <= RTOL_SAME for v in out.values() if "bitwise" in v
    )
    bitwise = labels_ok and all(v["bitwise"] for v in out.values() if "bitwise" in v)
    return {"same": labels_ok and floats_ok, "bitwise": bitwise, "labels_and_steps_equal": labels_ok, "arrays": out}


def run_one(name, args, tmp, rnd):
    out = os.path.join(tmp, f"{name}_r{rnd}")
    os.makedirs(out)
    env = dict(os.environ, XLA_FLAGS=(SETTINGS[name][0] + " " + ONE_THREAD).strip())
    env.setdefault("PYTHONHASHSEED", "0")
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", out]
    cmd += ["--n", str(args.n), "--stiff-n", str(args.stiff_n), "--lanes", str(args.lanes)]
    cmd += ["--repeats", str(args.repeats)]
    t = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
    wall = time.perf_counter() - t
    if p.returncode != 0 or not os.path.exists(os.path.join(out, "rec.json")):
        tail = (p.stderr or "").strip().splitlines()[-3:]
        return None, out, {"returncode": p.returncode, "stderr_tail": tail, "wall_s": wall}
    with open(os.path.join(out, "rec.json")) as f:
        rec = json.load(f)
    rec["wall_s"] = wall
    return rec, out, None


def spread(xs):
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs), "values": xs}


def summarise(names, recs, dirs, failures, ref_dir):
    """Per setting: medians/ranges over rounds, paired speedups against default, agreement."""
    rounds = sorted({r for (_, r) in recs})
    solvers = sorted({s for rec in recs.values() for s in rec["solvers"]})
    table = {}
    for name in names:
        row = {"xla_flags": SETTINGS[name][0], "note": SETTINGS[name][1]}
        if name in failures:
            row["failed"] = failures[name]
        mine = [recs[(name, r)] for r in rounds if (name, r) in recs]
        if not mine:
            table[name] = row
            continue
        row["rhs_ns_per_lane"] = {
            L: spread([rec["rhs_ns_per_lane"][L] for rec in mine]) for L in mine[0]["rhs_ns_per_lane"]
        }
        row["traj_per_s"] = {s: spread([rec["solvers"][s]["traj_per_s"] for rec in mine]) for s in solvers}
        cpu = all("rhs_cpu_ns_per_lane" in rec for rec in mine)
        if cpu:
            row["rhs_cpu_ns_per_lane"] = {
                L: spread([rec["rhs_cpu_ns_per_lane"][L] for rec in mine]) for L in mine[0]["rhs_cpu_ns_per_lane"]
            }
            row["traj_per_cpu_s"] = {s: spread([rec["solvers"][s]["traj_per_cpu_s"] for rec in mine]) for s in solvers}
        row["steps_per_traj"] = {s: mine[0]["solvers"][s]["steps_per_traj"] for s in solvers}
        row["compile_and_first_run_s"] = {
            s: spread([rec["solvers"][s]["compile_and_first_run_s"] for rec in mine]) for s in solvers
        }
        # Paired (same round) ratios against the default process: > 1 is faster than default.
        sp = {}
        for L in mine[0]["rhs_ns_per_lane"]:
            sp[f"rhs_{L}"] = spread(
                [
                    recs[("default", r)]["rhs_ns_per_lane"][L] / recs[(name, r)]["rhs_ns_per_lane"][L]
                    for r in rounds
                    if (name, r) in recs and ("default", r) in recs
                ]
            )
        for s in solvers:
            sp[s] = spread(
                [
                    recs[(name, r)]["solvers"][s]["traj_per_s"] / recs[("default", r)]["solvers"][s]["traj_per_s"]
                    for r in rounds
                    if (name, r) in recs and ("default", r) in recs
                ]
            )
        if cpu:
            paired = [r for r in rounds if (name, r) in recs and ("default", r) in recs]
            for L in mine[0]["rhs_cpu_ns_per_lane"]:
                sp[f"rhs_{L}_cpu"] = spread(
                    [
                        recs[("default", r)]["rhs_cpu_ns_per_lane"][L] / recs[(name, r)]["rhs_cpu_ns_per_lane"][L]
                        for r in paired
                    ]
                )
            for s in solvers:
                sp[f"{s}_cpu"] = spread(
                    [
                        recs[(name, r)]["solvers"][s]["traj_per_cpu_s"]
                        / recs[("default", r)]["solvers"][s]["traj_per_cpu_s"]
                        for r in paired
                    ]
                )
        row["speedup_vs_default"] = sp
        checks = [compare(ref_dir, dirs[(name, r)]) for r in rounds if (name, r) in recs]
        row["results"] = {
            "same_within_1e-12": all(c["same"] for c in checks),
            "bitwise": all(c["bitwise"] for c in checks),
            "labels_and_steps_equal": all(c["labels_and_steps_equal"] for c in checks),
            "first_process": checks[0]["arrays"],
        }
        table[name] = row
    return table


def print_table(table):
    def m(d):
        return f"{d['median']:.1f}" if d else "–"

    def r(d):
        return f"×{d['median']:.3f} [{d['min']:.3f}–{d['max']:.3f}]" if d else "–"

    for name, row in table.items():
        if "rhs_ns_per_lane" not in row:
            print(f"{name:22s} FAILED: {row.get('failed')}")
            continue
        rhs, tp, sp = row["rhs_ns_per_lane"], row["traj_per_s"], row["speedup_vs_default"]
        res = row["results"]
        same = "bitwise" if res["bitwise"] else ("≤1e-12" if res["same_within_1e-12"] else "DIFFERENT")
        print(
            f"{name:22s} rhs16 {m(rhs['16'])} ns {r(sp['rhs_16'])}  rhs64 {m(rhs['64'])} ns {r(sp['rhs_64'])}  "
            + "  ".join(f"{s} {m(tp[s])}/s {r(sp[s])}" for s in tp)
            + f"  results {same}"
        )
        if "traj_per_cpu_s" in row:
            rc, tc = row["rhs_cpu_ns_per_lane"], row["traj_per_cpu_s"]
            print(
                f"{'  (CPU time)':22s} rhs16 {m(rc['16'])} ns {r(sp['rhs_16_cpu'])}  rhs64 {m(rc['64'])} ns "
                f"{r(sp['rhs_64_cpu'])}  " + "  ".join(f"{s} {m(tc[s])}/cpu-s {r(sp[s + '_cpu'])}" for s in tc)
            )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 rounds, 120/100 starts, 4 settings")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--n", type=int, default=300, help="benign starts (Dopri8, Tsit5)")
    ap.add_argument("--stiff-n", type=int, default=200, help="stiff starts (Kvaerno5); 0 skips it")
    ap.add_argument("--lanes", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=2, help="timed runs per process after the first (best of)")
    ap.add_argument("--flags", nargs="*", default=None, help=f"settings to run (default all): {list(SETTINGS)}")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per process")
    ap.add_argument("--json", default=os.path.join(HERE, "xla_flags.json"))
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        args.out = args.worker
        return worker(args)
    if args.quick:
        args.rounds, args.n, args.stiff_n = 2, 120, 100
    names = args.flags or (QUICK_SETTINGS if args.quick else list(SETTINGS))
    names = ["default"] + [n for n in names if n != "default"]
    unknown = [n for n in names if n not in SETTINGS]
    if unknown:
        ap.error(f"unknown settings {unknown}; known: {list(SETTINGS)}")

    t0 = time.perf_counter()
    recs, dirs, failures = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="xla_flags_") as tmp:
        for rnd in range(args.rounds):
            k = rnd % len(names)
            for name in names[k:] + names[:k]:  # rotated: each setting meets drift at a different place
                if name in failures:
                    continue
                rec, out, fail = run_one(name, args, tmp, rnd)
                if fail:
                    failures[name] = fail
                    print(f"round {rnd} {name}: FAILED {fail}", flush=True)
                    continue
                recs[(name, rnd)], dirs[(name, rnd)] = rec, out
                print(
                    f"round {rnd} {name:22s} rhs16 {rec['rhs_ns_per_lane']['16']:.0f} ns  "
                    + "  ".join(f"{s} {v['traj_per_s']:.1f}/s" for s, v in rec["solvers"].items())
                    + f"  ({rec['wall_s']:.0f} s)",
                    flush=True,
                )
        if ("default", 0) not in recs:
            raise SystemExit("the default-flag process failed; nothing to compare against")
        ref_dir = dirs[("default", 0)]
        table = summarise(names, recs, dirs, failures, ref_dir)
    wall = time.perf_counter() - t0
    import jax
    import jaxlib

    report = {
        "what": "XLA:CPU flags A/B for the lane engine, one thread, fresh process per setting, rounds interleaved",
        "command": "python benchmarks/xla_flags.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "cpu_count": os.cpu_count(),
        "load_average_at_end": os.getloadavg(),
        "settings": {
            "rounds": args.rounds,
            "n_benign": args.n,
            "n_stiff": args.stiff_n,
            "lanes": args.lanes,
            "repeats_per_process": args.repeats,
            "one_thread_flags": ONE_THREAD,
            "same_means": f"labels and step counts equal, floats within {RTOL_SAME} relative (absolute below 1)",
            "reference": "the round-0 default-flag process (default's own later rounds show the run-to-run noise)",
            "speedup": "per round, setting rate / default rate in the same round; median [min–max] over rounds",
            "cpu_time": "*_cpu: the same from process CPU time (time.process_time), less sensitive to other jobs",
        },
        "wall_s": wall,
        "flags": table,
    }
    with open(args.json, "w") as f:
        json.dump(report, f, indent=2)
    print_table(table)
    print(f"wall {wall:.0f} s; wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
