"""Probe: integrate the paper's scenarios with several diffrax solvers and tolerances in a
given formulation, and print what each run's honest label says.

These are the measurements behind the "numerical traps" section of docs/paper-notes.md:

    python studies/probe_integrators.py --formulation natural                    # 300 000 steps
    python studies/probe_integrators.py --formulation barrier --max-steps 2000000 --config tight

Small sizes (used by the test-suite): ``--t1 5 --max-steps 2000``.
"""

import argparse
import time

import jax
import numpy as np

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache

CONFIGS = (
    dict(solver="tsit5", rtol=1e-3, atol=1e-6),
    dict(solver="tsit5", rtol=1e-10, atol=1e-12),
    dict(solver="kvaerno5", rtol=1e-10, atol=1e-10),
    dict(solver="kvaerno5", rtol=1e-12, atol=1e-12),
    dict(solver="dopri8", rtol=1e-12, atol=1e-12),
)


TIGHT = (
    dict(solver="tsit5", rtol=1e-10, atol=1e-12),
    dict(solver="dopri8", rtol=1e-10, atol=1e-12),
    dict(solver="kvaerno5", rtol=1e-10, atol=1e-12),
)


def probe(n: int, t1: float, max_steps: int, configs=CONFIGS, formulation: str = "natural"):
    """Run every config on scenario ``n``; return one dict of results per config."""
    sc = lb.scenario(n)
    rows = []
    for cfg in configs:
        kw = dict(max_steps=max_steps, formulation=formulation, **cfg)
        lb.simulate(sc.x0, sc.params, min(t1, 1e-3), **kw, settings=lb.Settings()).outcome.block_until_ready()
        t = time.perf_counter()
        tr = lb.simulate(sc.x0, sc.params, t1, **kw, settings=lb.Settings())
        jax.block_until_ready(tr)
        wall = time.perf_counter() - t
        v = np.asarray(tr.valid)
        ys = np.asarray(tr.ys)[v]
        if formulation == "barrier":  # 1 − tanh η, exact
            m = np.exp(-2 * np.abs(ys[:, 8]))
            margin_u = 2 * m / (1 + m)
        else:
            margin_u = 1 - np.abs(ys[:, 8]) / float(sc.params.limits.vel_max[2])
        rows.append(
            dict(
                scenario=n,
                **cfg,
                label=tr.label,
                t_end=float(tr.t_end),
                steps=int(tr.num_steps),
                rejected=int(tr.num_rejected),
                wall_s=wall,
                formulation=formulation,
                final_distance=float(tr.final_distance),
                min_rel_margin_u=float(np.min(margin_u)),
                max_L_rise=float(tr.max_L_rise),
            )
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=int, action="append", choices=(1, 2), help="repeatable; default both")
    ap.add_argument("--t1", type=float, default=300.0)
    ap.add_argument("--max-steps", type=int, default=300_000)
    ap.add_argument("--formulation", choices=("natural", "barrier"), default="natural")
    ap.add_argument("--config", choices=("all", "tight"), default="all", help="solver/tolerance set")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    configs = CONFIGS if args.config == "all" else TIGHT
    print(
        f"{'sc':>2} {'solver':>9} {'rtol':>6} {'label':>18} {'t_end':>10} {'steps':>7} {'wall s':>7} "
        f"{'min 1-|u|/umax':>14} {'max L rise':>10}"
    )
    rows = []
    for n in args.scenario or [1, 2]:
        for r in probe(n, args.t1, args.max_steps, configs, args.formulation):
            rows.append(r)
            print(
                f"{r['scenario']:>2} {r['solver']:>9} {r['rtol']:>6.0e} {r['label']:>18} {r['t_end']:>10.4f} "
                f"{r['steps']:>7} {r['wall_s']:>7.1f} {r['min_rel_margin_u']:>14.3e} {r['max_L_rise']:>10.3g} "
                f"{r['final_distance']:>10.3g}",
                flush=True,
            )
    return rows


if __name__ == "__main__":
    main()
