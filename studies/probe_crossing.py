"""The lateral motion of scenario 1 as it runs into the target crossing (docs/numerics.md, section 2).

Integrates scenario 1 with the independent numba field and DOP853 loop of
``benchmarks/numba_baseline.py`` (rtol 1e-10, atol 1e-12) in segments that end 1, 1e-1, …, 10^-k s
before the crossing; each segment restarts its clock at 0 (the system is autonomous), so the
float64 spacing of t = 85 s does not limit the steps. Prints, per segment end, ρ²/G, D1/G, the
lateral-to-vertical barrier ratio (γ1/D1)/(γ3/D3), D3/G and the accepted steps of the segment.
Needs numba (the ``bench`` extra).

    python studies/probe_crossing.py                  # to 1e-8 s before the crossing, ≈ 30 s
    python studies/probe_crossing.py --decades 1      # smoke size
"""

import argparse
import sys
from pathlib import Path

import numpy as np

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

T_CROSS = 85 + 3.4884232647886438e-6  # the vertical reduction's crossing (studies/data/vertical_reference.json)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--decades", type=int, default=8, help="last segment ends 10^-decades s before the crossing")
    ap.add_argument("--rtol", type=float, default=1e-10)
    ap.add_argument("--atol", type=float, default=1e-12)
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    import numba_baseline as nb
    from throughput import to_barrier_np

    if nb.compiled() is None:
        raise SystemExit("probe_crossing needs numba (pip install -e '.[bench]')")
    sc = lb.scenario(1)
    p = sc.params
    dop = nb.compiled()[1]
    tab, q = nb._tableau(), nb.param_vector(p)
    vmax, gam = np.asarray(p.limits.vel_max), np.asarray(p.gains.gamma)
    y, t, rows = to_barrier_np(np.asarray(sc.x0), p), 0.0, []
    for k in range(args.decades + 1):
        t_next = T_CROSS - 10.0**-k
        y_new, steps, _, ok = dop(y, q, t_next - t, args.rtol, args.atol, 50_000_000, *tab)
        if not ok:
            print(f"to {10.0**-k:.0e} s before the crossing: the step fell below the time spacing after {steps} steps")
            break
        y, t = y_new, t_next
        e = y[:3]
        m = np.exp(-2 * np.abs(y[6:]))
        D = 2 * vmax**2 * m / (1 + m) ** 2
        G = 0.5 * e @ e + float(p.gains.eps) ** 2
        row = {
            "before_crossing_s": 10.0**-k,
            "rho2_over_G": 0.5 * (e[0] ** 2 + e[1] ** 2) / G,
            "D1_over_G": D[0] / G,
            "lateral_to_vertical_barrier": (gam[0] / D[0]) / (gam[2] / D[2]),
            "D3_over_G": D[2] / G,
            "steps": int(steps),
        }
        rows.append(row)
        print("  ".join(f"{key} {val:.3g}" for key, val in row.items()), flush=True)
    return rows


if __name__ == "__main__":
    main()
