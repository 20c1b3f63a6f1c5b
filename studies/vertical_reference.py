"""Extended-precision reference of the vertical reduction of scenario 1 over the paper's 0–300 s.

With l → 0, x = y = 0, v = w = 0, level attitude and no rotation, the closed loop (31) reduces
exactly to (e, u), e = z − τ3 (``studies/mp_reference.py``). From Table 1's height and vertical
speed (e0 = −85 m, u0 = 0.5 m/s) it is integrated by an mpmath Taylor method, twice at different
precisions (the second is the accuracy check of the first), and stored with the fingerprint of the
inputs in ``studies/data/vertical_reference.json``; ``tests/test_arrival.py`` checks the float64
model against it. The run takes ≈ 3 min on one core.

    python studies/vertical_reference.py                       # rewrite the data file
    python studies/vertical_reference.py --out /tmp/v.json --t1 90 --dps 30   # smoke size
"""

import argparse
import time
from pathlib import Path

import mpmath as mp
from mp_reference import integrate_vertical, vertical_params

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.store import fingerprint, write_json

DATA = Path(__file__).resolve().parent / "data" / "vertical_reference.json"
E0, U0 = -85.0, 0.5  # Table 1: z = 0 with τ3 = 85 m, u = 0.5 m/s
EXTRA_TIMES = (84.0, 84.99, 85.01, 86.0, 165.0, 175.0, 248.0, 250.0)


def output_times(t1: float) -> list[float]:
    """Every 10 s and a few times around the first crossing and the turn-around, up to ``t1``."""
    ts = {float(t) for t in range(0, int(t1) + 1, 10)} | {t for t in EXTRA_TIMES if t <= t1} | {float(t1)}
    return sorted(t for t in ts if t <= t1)


def reduction_meta(params) -> dict:
    """The inputs the reduced model depends on (as strings, exactly) and the start: the file's identity."""
    P = vertical_params(params)
    return {
        "model": "vertical reduction of eq. (31), l -> 0 (studies/mp_reference.py)",
        "e0": E0,
        "u0": U0,
        "constants": {k: mp.nstr(v, 30) for k, v in sorted(P.items())},
    }


def reference_fingerprint(params) -> str:
    return fingerprint(reduction_meta(params))


def compute(params, times, dps: int, order: int) -> tuple[list, int, float]:
    t = time.perf_counter()
    out, steps = integrate_vertical(E0, U0, params, times, dps=dps, order=order)
    return out, steps, time.perf_counter() - t


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(DATA), help="data file (default %(default)s)")
    ap.add_argument("--t1", type=float, default=300.0)
    ap.add_argument("--dps", type=int, default=50, help="digits of the reference run")
    ap.add_argument("--check-dps", type=int, default=None, help="digits of the check run (default dps − 10)")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    params = lb.scenario(1).params
    times = output_times(args.t1)
    check_dps = args.check_dps or max(args.dps - 10, 20)
    ref, steps, wall = compute(params, times, args.dps, 20)
    chk, steps_chk, wall_chk = compute(params, times, check_dps, 24)
    rows, worst = [], mp.mpf(0)
    with mp.workdps(args.dps):
        for (t, e, u, m), (_, e2, _, _) in zip(ref, chk, strict=True):
            diff = abs(e - e2)
            worst = max(worst, diff)
            rows.append({"t": t, "e": mp.nstr(e, 25), "u": mp.nstr(u, 25), "one_minus_u": mp.nstr(m, 15)})
            rows[-1]["e_check_diff"] = float(diff)
    doc = {
        "fingerprint": reference_fingerprint(params),
        "inputs": reduction_meta(params),
        "method": {
            "reference": {"dps": args.dps, "order": 20, "steps": steps, "wall_s": round(wall, 1)},
            "check": {"dps": check_dps, "order": 24, "steps": steps_chk, "wall_s": round(wall_chk, 1)},
            "max_e_diff_m": float(worst),
        },
        "rows": rows,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, doc)
    print(f"{out}: {len(rows)} times to {args.t1:g} s, {steps} + {steps_chk} steps, {wall + wall_chk:.0f} s")
    print(f"reference vs check (dps {args.dps} vs {check_dps}): max |Δe| = {float(worst):.2e} m")
    for r in rows:
        print(f"  t = {r['t']:7.2f} s  e = {float(r['e']):+.12f} m  u = {float(r['u']):+.12f} m/s")
    return doc


if __name__ == "__main__":
    main()
