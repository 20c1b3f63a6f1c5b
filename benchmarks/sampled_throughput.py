"""Speed of sampled-data sweeps (issue 36, item 7): lbcs_jax's implemented loop against a numba loop.

    python benchmarks/sampled_throughput.py                 # 1000 starts × 60 s: writes sampled_throughput.json
    python benchmarks/sampled_throughput.py --quick --json out.json   # 4 starts × 1 s, the lbcs_jax side only

The row: 1000 starts × 60 s at 500 Hz with rotor limits (thrust-to-weight 2), eq. (30) sampled and held
(zero-order hold), through eq. (4) with each Ω_i² clipped to [0, Ω_max²], the plant eq. (6) integrated by
one RK4 step per period (lbcs_jax's defaults, ``sampled.DEFAULT_METHOD``, ``DEFAULT_SUBSTEPS``), D(L)
checked after every step. No noise, wind, gusts, mismatch or delay.

The workload (``workload``) is chosen so that every trajectory runs the whole horizon: a numba loop stops
at a violation, lbcs_jax's scan runs every period of the horizon (masked after a stop), so a workload that
violates early would time the two on different work. Table 1's gains violate within ≈ 0.1 s at every
rate (docs/studies/robustness.md): their barrier sum B ≈ 670 makes eq. (30) ask for a vertical
acceleration of (1 + B)·e_z ≈ 50 m/s² at 8 cm from τ, past what thrust-to-weight 2 delivers (the thrust
vector is clipped along its direction), and γ3 = 1e-6 leaves the u bound unguarded, so the vehicle runs
through it. Here:

- gains ξ = (1, 1, 1), γ = (1, …, 1), δ = (1, 1, 3, 2, 1, 5) and velocity bounds 2 m/s, 2 rad/s
  (everything else Table 1's): B ≈ 10 at rest, so the commanded vertical acceleration at 1 m from τ is
  ≈ 11 m/s², about what thrust-to-weight 2 leaves above hover (≈ 9.8 m/s²; starts below τ are clipped
  for their first periods), and δ3 = 3 damps the vertical mode (ω ≈ 3.3 rad/s) at a 2 ms period that is
  far below its time scale (Table 1's δ3 = 1000 is a 1 ms mode);
- starts on the vertical through τ, level and at rest, z − τ3 uniform in [−1, 1] m. Level: eq. (30)'s
  U1x, U1y divide by attitude factors that vanish at level attitude, so any lateral request near level
  becomes a thrust far beyond the rotors' (docs/paper-notes.md, "The implemented loop"); from a level
  start on the vertical the posture term of eq. (8) tilts the vehicle while the lateral errors stay
  ≈ 0, and U1x, U1y stay small. Measured with the numba loop on 1000 starts each: tilted starts
  (angles uniform in ±0.05 rad) lose 16 to the u bound, most within 0.5 s; lateral offsets uniform in
  ±1 cm lose all 1000 to it, at ≈ 0.2 s.

Measured, side by side in one run, at equal accuracy (the same method and step on both sides):

- lbcs_jax: ``jax.jit(jax.vmap(simulate_implemented_batchable))`` over the starts, the parameters and
  the implementation closed over, the starts split into one chunk per worker thread (``--workers``,
  default one per core this process may use, like ``lbcs_jax.sweep``), each chunk one call of the
  compiled program; compilation (ahead of time, once) is timed apart. Also
  ``lbcs_jax.implemented_sweep.sweep_implemented`` as shipped (chunks of 64 one after another, the
  implementation passed to its compiled program as an argument) on the first ``--sweep-n`` starts,
  after a warm-up call that compiles it. A sampled run costs the same for every start that runs the
  whole horizon, so a subset's rate is the rate.
- numba (``benchmarks/numba_sampled.py``, written from the paper independently): ``prange`` over all the
  starts, and one thread on the first ``--sweep-n``; compile timed apart.
- agreement: labels, and the final states of every start against lbcs_jax's (largest difference relative
  to the state's magnitude); ``full_horizon_fraction`` on both sides (runs that reached t1 inside D(L)).
- the machine: CPU, cores, the load average before and after (the timings are wall-clock: other work on
  the machine slows either side).

``--quick``: 4 starts over 1 s, no ``sweep_implemented`` row (for tests; the rates mean little).
"""

import argparse
import json
import math
import os
import platform
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import lbcs_jax as lb
from lbcs_jax.implemented_sweep import sweep_implemented
from lbcs_jax.sampled import (
    DEFAULT_METHOD,
    DEFAULT_SUBSTEPS,
    IMPLEMENTED_OUTCOMES,
    grid,
    is_noisy,
    simulate_implemented_batchable,
)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numba_sampled  # noqa: E402

OUT = HERE / "sampled_throughput.json"
GAINS = dict(
    xi=(1.0, 1.0, 1.0),
    gamma=(1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
    delta=(1.0, 1.0, 3.0, 2.0, 1.0, 5.0),
    vel_max=(2.0, 2.0, 2.0, 2.0, 2.0, 2.0),
)
"""The overrides of Table 1 (``lb.make_params``) of the workload (module docstring: why)."""
RATE_HZ = 500.0
THRUST_TO_WEIGHT = 2.0
T1 = 60.0
Z_SPREAD = 1.0
"""Starts: z − τ3 uniform in [−Z_SPREAD, Z_SPREAD] m, on the vertical through τ, level, at rest."""
QUICK = {"n": 4, "t1": 1.0, "sweep_n": 0}


def workload(n: int, *, seed: int = 0):
    """(params, starts (n, 12), t1 s, control rate Hz, thrust-to-weight) of the benchmark row."""
    p = lb.make_params(**GAINS)
    rng = np.random.default_rng(seed)
    x0s = np.zeros((n, 12))
    x0s[:, 0:3] = np.asarray(p.target.tau)
    x0s[:, 2] += rng.uniform(-Z_SPREAD, Z_SPREAD, n)
    return p, x0s, T1, RATE_HZ, THRUST_TO_WEIGHT


def implementation(rate_hz: float = RATE_HZ, thrust_to_weight: float = THRUST_TO_WEIGHT) -> lb.Implementation:
    """The implementation of the row: sampled at ``rate_hz`` with rotor limits, nothing else."""
    return lb.Implementation(control_rate_hz=rate_hz, thrust_to_weight=thrust_to_weight)


def machine() -> dict:
    """The facts a reader needs to compare these timings with others."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = os.cpu_count()
    info = {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "usable_cores": usable,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "jax": jax.__version__,
        "devices": str(jax.devices()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    if numba_sampled.numba is not None:
        info["numba"] = numba_sampled.numba.__version__
        info["numba_threads"] = int(numba_sampled.numba.get_num_threads())
    return info


def _loadavg():
    try:
        return list(os.getloadavg())
    except OSError:  # pragma: no cover
        return None


def jax_rows(params, x0s, t1, imp, *, workers: int, settings: lb.Settings | None = None) -> dict:
    """lbcs_jax's jit + vmap over ``workers`` equal chunks, one thread each (module docstring)."""
    s = lb.Settings() if settings is None else settings
    every = grid(t1, float(imp.control_rate_hz), s.n_save)
    run = partial(
        simulate_implemented_batchable,
        settings=s,
        method=DEFAULT_METHOD,
        substeps=DEFAULT_SUBSTEPS,
        noisy=is_noisy(imp),  # as simulate_implemented and sweep_implemented set it
    )
    f = jax.jit(jax.vmap(lambda x: run(x, params, t1, imp, every)))
    n = len(x0s)
    workers = max(1, min(workers, n))
    cs = math.ceil(n / workers)
    pad = np.concatenate([np.arange(n), np.full(workers * cs - n, n - 1)])
    chunks = [jnp.asarray(x0s[pad[i * cs : (i + 1) * cs]]) for i in range(workers)]
    t = time.perf_counter()
    compiled = f.lower(chunks[0]).compile()
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    with ThreadPoolExecutor(workers) as ex:
        outs = list(ex.map(lambda c: jax.block_until_ready(compiled(c)), chunks))
    wall = time.perf_counter() - t
    rows = {k: np.concatenate([np.asarray(getattr(o, k)) for o in outs])[:n] for k in ("outcome", "t_end", "x_end")}
    rows["n_samples"] = np.concatenate([np.asarray(o.n_samples) for o in outs])[:n]
    rows["saturation_fraction"] = np.concatenate([np.asarray(o.saturation_fraction) for o in outs])[:n]
    return {
        "rows": rows,
        "traj_per_s": n / wall,
        "wall_s": wall,
        "compile_s": compile_s,
        "workers": workers,
        "chunk": cs,
        "ns_per_period_per_core": wall * workers / (n * math.ceil(t1 * float(imp.control_rate_hz) * (1 - 1e-12))) * 1e9,
    }


def sweep_rows(params, x0s, t1, imp) -> dict:
    """``sweep_implemented`` as shipped, after a warm-up call (a 1 ms horizon) that compiles it."""
    kw = dict(implementation=imp, progress=False, per_sample_seeds=False)
    t = time.perf_counter()
    sweep_implemented(x0s, params, 1e-3, **kw)
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    rows = sweep_implemented(x0s, params, t1, **kw)
    wall = time.perf_counter() - t
    return {"rows": rows, "traj_per_s": len(x0s) / wall, "wall_s": wall, "warmup_s": compile_s, "n": len(x0s)}


def full_horizon(outcome_labels, t_end, t1) -> np.ndarray:
    """Runs that reached t1 inside D(L) (neither ``violated`` nor ``nonfinite``)."""
    lab = np.asarray(outcome_labels, dtype=object)
    return (lab != "violated") & (lab != "nonfinite") & np.isclose(np.asarray(t_end, float), t1, rtol=0, atol=1e-9)


def agreement(jax_x, jax_labels, nb_x, nb_labels) -> dict:
    """Labels and final states, lbcs_jax against numba, start by start."""
    jx, nx = np.asarray(jax_x, float), np.asarray(nb_x, float)
    scale = np.maximum(np.max(np.abs(jx), axis=1), 1e-300)
    rel = np.max(np.abs(jx - nx), axis=1) / scale
    return {
        "labels_equal_fraction": float(np.mean(np.asarray(jax_labels, object) == np.asarray(nb_labels, object))),
        "max_rel_final_state_diff": float(np.max(rel)),
        "max_abs_final_position_diff_m": float(np.max(np.abs(jx[:, 0:3] - nx[:, 0:3]))),
        "max_abs_final_angle_diff_rad": float(np.max(np.abs(jx[:, 3:6] - nx[:, 3:6]))),
    }


def _counts(labels) -> dict:
    u, c = np.unique(np.asarray(labels, dtype=str), return_counts=True)
    return {str(k): int(v) for k, v in zip(u, c, strict=True)}


def parse_args(argv=None):
    """The command line; ``--quick`` replaces --n, --t1 and --sweep-n by :data:`QUICK`."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="4 starts over 1 s, no sweep_implemented row (tests)")
    ap.add_argument("--n", type=int, default=1000, help="starts (default %(default)d)")
    ap.add_argument("--t1", type=float, default=T1, help="horizon, s (default %(default)g)")
    ap.add_argument(
        "--sweep-n",
        type=int,
        default=250,
        help="starts for sweep_implemented and numba's one thread (default %(default)d; 0: skip the sweep row)",
    )
    ap.add_argument("--workers", type=int, default=None, help="lbcs_jax threads (default: usable cores)")
    ap.add_argument("--no-numba", dest="numba", action="store_false", help="leave the numba loop out")
    ap.add_argument("--json", default=str(OUT), help="where to write the report (default %(default)s)")
    args = ap.parse_args(argv)
    if args.quick:
        vars(args).update(QUICK)
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    params, x0s, _, rate, tw = workload(args.n)
    t1 = float(args.t1)
    imp = implementation(rate, tw)
    info = machine()
    workers = args.workers or info["usable_cores"] or 1
    report = {
        "row": f"{args.n} starts × {t1:g} s at {rate:g} Hz with rotor limits",
        "machine": info,
        "workload": {
            "n": args.n,
            "t1_s": t1,
            "rate_hz": rate,
            "thrust_to_weight": tw,
            "method": DEFAULT_METHOD,
            "substeps": DEFAULT_SUBSTEPS,
            "periods_per_traj": math.ceil(t1 * rate * (1 - 1e-12)),
            "gains": GAINS,
            "starts": f"on the vertical through tau, level, at rest, z - tau3 uniform in [-{Z_SPREAD:g}, "
            f"{Z_SPREAD:g}] m (seed 0)",
            "why": "every start stays inside D(L) for the whole horizon (see the script's docstring): Table 1's "
            "gains violate the u bound within 0.1 s under rotor limits; these keep the commanded vertical "
            "acceleration within the thrust budget and the lateral requests near zero",
        },
        "loadavg_before": _loadavg(),
    }
    j = jax_rows(params, x0s, t1, imp, workers=workers)
    jl = np.asarray(IMPLEMENTED_OUTCOMES, dtype=object)[j["rows"]["outcome"]]
    jfull = full_horizon(jl, j["rows"]["t_end"], t1)
    report["lbcs_jax"] = {
        "what": "jax.jit(jax.vmap(simulate_implemented_batchable)), implementation closed over, one chunk per thread",
        "traj_per_s": j["traj_per_s"],
        "wall_s": j["wall_s"],
        "compile_s": j["compile_s"],
        "workers": j["workers"],
        "chunk": j["chunk"],
        "ns_per_period_per_core": j["ns_per_period_per_core"],
        "labels": _counts(jl),
        "full_horizon_fraction": float(np.mean(jfull)),
        "mean_saturation_fraction": float(np.mean(j["rows"]["saturation_fraction"])),
        "fraction_with_saturation": float(np.mean(j["rows"]["saturation_fraction"] > 0)),
    }
    ns_sub = min(args.sweep_n, args.n)
    if ns_sub > 0:
        sw = sweep_rows(params, x0s[:ns_sub], t1, imp)
        diff = float(np.max(np.abs(sw["rows"]["x_end"] - j["rows"]["x_end"][:ns_sub])))
        report["lbcs_jax_sweep_implemented"] = {
            "what": "lbcs_jax.implemented_sweep.sweep_implemented as shipped (chunks of 64 in turn, one thread)",
            "n": ns_sub,
            "traj_per_s": sw["traj_per_s"],
            "wall_s": sw["wall_s"],
            "warmup_s": sw["warmup_s"],
            "max_abs_final_state_diff_vs_jit_vmap": diff,
        }
    if args.numba and numba_sampled.numba is not None:
        nb = numba_sampled.run(params, x0s, t1, rate_hz=rate, thrust_to_weight=tw, parallel=True)
        nfull = full_horizon(nb["label"], nb["t_end"], t1)
        report["numba"] = {
            "what": "benchmarks/numba_sampled.py, prange over the starts",
            "traj_per_s": len(x0s) / nb["wall_s"],
            "wall_s": nb["wall_s"],
            "compile_s": nb["compile_s"],
            "threads": info.get("numba_threads"),
            "labels": _counts(nb["label"]),
            "full_horizon_fraction": float(np.mean(nfull)),
            "ns_per_period_per_core": nb["wall_s"] * info.get("numba_threads", 1) / np.sum(nb["n_samples"]) * 1e9,
        }
        if ns_sub > 0:
            one = numba_sampled.run(params, x0s[:ns_sub], t1, rate_hz=rate, thrust_to_weight=tw, parallel=False)
            report["numba_one_thread"] = {"n": ns_sub, "traj_per_s": ns_sub / one["wall_s"], "wall_s": one["wall_s"]}
        report["agreement"] = agreement(j["rows"]["x_end"], jl, nb["x_end"], nb["label"])
        report["ratio_lbcs_jax_over_numba"] = report["lbcs_jax"]["traj_per_s"] / report["numba"]["traj_per_s"]
        if ns_sub > 0:
            report["ratio_one_thread"] = (
                report["lbcs_jax_sweep_implemented"]["traj_per_s"] / (report["numba_one_thread"]["traj_per_s"])
            )
    else:
        report["numba"] = {"error": "numba is not installed (pip install -e '.[bench]')" if args.numba else "skipped"}
    report["loadavg_after"] = _loadavg()
    Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    print(markdown_table(report))
    print(f"wrote {args.json}")
    return report


def markdown_table(report: dict) -> str:
    """The table of docs/performance.md (``benchmarks/perf_tables.py`` prints it)."""
    jx, nb = report["lbcs_jax"], report.get("numba", {})
    sw, one = report.get("lbcs_jax_sweep_implemented"), report.get("numba_one_thread")
    lines = [
        "| row | lbcs_jax jit + vmap traj/s (threads) | numba prange traj/s (threads) | lbcs_jax / numba "
        "| sweep_implemented traj/s, one thread | numba one thread traj/s | full horizon, lbcs_jax / numba "
        "| labels equal | largest final-state difference (relative) | compile s, lbcs_jax / numba |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    if "error" in nb:
        nb_cells = ["n/a"] * 2
        ratio = full = agree = diff = "n/a"
        comp = f"{jx['compile_s']:.1f} / n/a"
    else:
        ag = report["agreement"]
        nb_cells = [f"{nb['traj_per_s']:.1f} ({nb['threads']})", f"{one['traj_per_s']:.1f}" if one else "n/a"]
        ratio = f"**{report['ratio_lbcs_jax_over_numba']:.2f}×**"
        full = f"{jx['full_horizon_fraction']:.3f} / {nb['full_horizon_fraction']:.3f}"
        agree = f"{ag['labels_equal_fraction']:.3f}"
        diff = f"{ag['max_rel_final_state_diff']:.1e}"
        comp = f"{jx['compile_s']:.1f} / {nb['compile_s']:.1f}"
    sw_cell = f"{sw['traj_per_s']:.1f} ({sw['n']} starts)" if sw else "n/a"
    lines.append(
        f"| {report['row']} | {jx['traj_per_s']:.1f} ({jx['workers']}) | {nb_cells[0]} | {ratio} | {sw_cell} "
        f"| {nb_cells[1]} | {full} | {agree} | {diff} | {comp} |"
    )
    m = report["machine"]
    load = report.get("loadavg_before")
    lines.append("")
    lines.append(
        f"{m['cpu']}, {m['usable_cores']} usable cores; jax {m['jax']}"
        + (f", numba {m['numba']}" if "numba" in m else "")
        + (f"; load average {load[0]:.2f} before the run" if load else "")
        + f". Per period and core: lbcs_jax {jx['ns_per_period_per_core']:.0f} ns"
        + ("" if "error" in nb else f", numba {nb['ns_per_period_per_core']:.0f} ns")
        + "."
    )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
