"""How far is the paper's decoupled-thrust model from a real quadrotor?

For scenarios 1 and 2: realizability metrics along the paper-model trajectory (up to where it
can be integrated), the physical single-thrust model over the same horizon, and a sweep of
starts around the target with the physical model. Writes figures and a JSON of numbers.

    python studies/realizability.py --out out_realizability            # ≈ 2 min on 2 cores
    python studies/realizability.py --out /tmp/z --t1 5 --max-steps 3000 --n 2   # smoke size
"""

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.realizability import realizability, summarize_realizability
from lbcs_jax.reproduce import REPRODUCE_SETTINGS, run_scenario
from lbcs_jax.sweep import place, roa_summary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--t1", type=float, default=300.0)
    ap.add_argument("--max-steps", type=int, default=1_000_000)
    ap.add_argument("--n", type=int, default=16, help="starts in the physical-model sweep")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    report = {}
    fig = Figure(figsize=(13, 8), layout="constrained")
    axs = fig.subplots(2, 2)
    for row, n in enumerate((1, 2)):
        settings = REPRODUCE_SETTINGS._replace(max_steps=args.max_steps)
        run = run_scenario(n, t1=args.t1, settings=settings)
        acc = run.acc
        summary = summarize_realizability(run.xs, acc, run.U, run.scenario.params)
        r = jax.vmap(realizability, (0, 0, 0, None))(
            jnp.asarray(run.xs), jnp.asarray(acc), jnp.asarray(run.U), run.scenario.params
        )
        sc = run.scenario
        physical = settings._replace(formulation="physical", lateral="full")  # the mirror law is the paper model's
        phys = lb.simulate(sc.x0, sc.params, args.t1, settings=physical)
        pv = np.asarray(phys.valid)
        report[f"scenario{n}"] = {
            "paper_model": {"outcome": run.traj.label, "t_end": float(run.traj.t_end), **summary},
            "physical_model": {
                "outcome": phys.label,
                "t_end": float(phys.t_end),
                "event_time": float(phys.event_time),
                "x_end": np.asarray(phys.x_end).tolist(),
                "final_distance_m": float(phys.final_distance),
                "closest_approach_m": float(np.min(np.linalg.norm(np.asarray(phys.ys)[pv, :3], axis=1))),
            },
        }
        a = axs[row, 0]
        a.semilogy(run.ts, np.maximum(np.asarray(r.required_tilt), 1e-12), label="tilt one thrust would need")
        a.semilogy(run.ts, np.maximum(np.asarray(r.tilt), 1e-12), label="actual tilt")
        a.set(xlabel="t (s)", ylabel="rad (log)", title=f"scenario {n}: paper model, tilt needed vs actual")
        a.legend(fontsize=8)
        b = axs[row, 1]
        tau = np.asarray(sc.params.target.tau)
        b.plot(run.ts, np.linalg.norm(run.xs[:, :2] - tau[:2], axis=1), label="paper model: horizontal distance")
        b.plot(
            np.asarray(phys.ts)[pv],
            np.linalg.norm(np.asarray(phys.xs)[pv, :2] - tau[:2], axis=1),
            label=f"physical model ({phys.label})",
        )
        b.plot(run.ts, np.abs(run.xs[:, 2] - tau[2]), ":", label="paper model: |z − τ3|")
        b.plot(np.asarray(phys.ts)[pv], np.abs(np.asarray(phys.xs)[pv, 2] - tau[2]), ":", label="physical: |z − τ3|")
        b.set(xlabel="t (s)", ylabel="m", title=f"scenario {n}: where each model goes")
        b.legend(fontsize=8)
    fig.savefig(out / "realizability.png", dpi=110)

    sc = lb.scenario(1)
    vals = lb.sample_box(jax.random.PRNGKey(2), args.n, [-2.0] * 3, [2.0] * 3)
    x0s = place(np.zeros(12), ["x", "y", "z"], vals, sc.params)
    res = {}
    for name in ("barrier", "physical"):
        s = lb.Settings(formulation=name, solver="tsit5", max_steps=min(args.max_steps, 30_000), n_save=121)
        rows = lb.sweep(x0s, sc.params, min(args.t1, 60.0), settings=s, chunk_size=min(args.n, 16), progress=False)
        res[name] = {**roa_summary(rows), "median_final_distance_m": float(np.median(rows.final_distance))}
    report["sweep_table1_offsets_2m"] = res
    report["wall_s"] = time.perf_counter() - t0
    (out / "realizability.json").write_text(json.dumps(report, indent=2, default=float))
    print(json.dumps(report, indent=1, default=float))
    return report


if __name__ == "__main__":
    main()
