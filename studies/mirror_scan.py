"""The mirror law on the 1-m start over ε, pair and tolerance (the table of docs/numerics.md, section 2).

1 m below the target at the speed bound, lateral offsets 1 mm and −2 mm, crossing at t = 1 s; prints,
per run, the label, the steps and the lateral energy after/before at G = 0.125 m² (t = 1.5 s against
0.5 s) for x and y, and the :func:`lbcs_jax.mirror.mirror_check` verdict. Energies from the internal
state (exact margins); the committed table was computed from the natural state (≤ 1 % apart there).

    python studies/mirror_scan.py                                   # the table: ≈ 2 h on 2 cores
    python studies/mirror_scan.py --eps 1e-3 --rtol 1e-8 --solver sundman_dp8   # one row, ≈ 10 s
"""

import argparse

import jax.numpy as jnp
import numpy as np

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.mirror import lateral_energies, mirror_check


def one_metre_start(eps, offset=(1e-3, -2e-3)):
    p = lb.scenario(1, eps=eps).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([*offset, -1.0])
    x0[8] = 1.0 - 1e-13
    return p, x0


def run(eps, solver, rtol, *, offset=(1e-3, -2e-3), max_steps=60_000_000) -> dict:
    p, x0 = one_metre_start(eps, offset)
    tr = lb.simulate(
        x0, p, 2.0, solver=solver, rtol=rtol, atol=rtol, n_save=21, max_steps=max_steps, settings=lb.Settings()
    )
    ys = np.asarray(tr.ys)
    e_before, e_after = (np.asarray(lateral_energies(jnp.asarray(ys[k]), p)) for k in (5, 15))
    checks = mirror_check(tr, p)
    return {
        "eps": eps,
        "solver": solver,
        "rtol": rtol,
        "label": tr.label,
        "steps": int(tr.num_steps),
        "energy_x": float(e_before[0]),
        "energy_y": float(e_before[1]),
        "ratio_x": float(e_after[0] / e_before[0]),
        "ratio_y": float(e_after[1] / e_before[1]),
        "kept": checks[0].kept if checks else None,
    }


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--eps", type=float, nargs="+", default=[1e-3, 1e-4, 1e-6, 1e-9, 1e-12])
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-8, 1e-10], help="rtol = atol")
    ap.add_argument("--solver", nargs="+", default=["sundman_dp8", "sundman_dp5"])
    ap.add_argument(
        "--offset",
        type=float,
        nargs=2,
        default=[1e-3, -2e-3],
        help="lateral offsets of the start, m (default 1e-3 -2e-3; 8e-3 8e-3 gives scenario 1's energy, ≈ 160)",
    )
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    rows = []
    for eps in args.eps:
        for rtol in args.rtol:
            for solver in args.solver:
                r = run(eps, solver, rtol, offset=tuple(args.offset))
                rows.append(r)
                print(
                    "  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()), flush=True
                )
    return rows


if __name__ == "__main__":
    main()
