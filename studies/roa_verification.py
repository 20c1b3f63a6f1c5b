"""Are a sweep config's samples confirmed by a second integration? (docs/studies/roa.md, "Verification").

Draws the samples of a `lbcs sweep` config as the sweep does (with ``--n`` in place of its ``n``),
integrates each with the config's settings and with its verification partner
(:func:`lbcs_jax.simulate.verification_partner`: the crossing solver at 10× tighter tolerances) and
prints, per sample, both labels, steps, final distances, where the two part at two tolerances
(1 µm and 1 mm + 1e-6·|e|) and where their L part (by more than ``lyap_atol + verify_L_rtol·|L|``:
the trap, the rest level and the band read L alone).

    python studies/roa_verification.py studies/configs/roa_table1.toml --n 8     # ≈ 3 min, one thread
"""

import argparse
import time

import jax

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.simulate import Settings, verification_partner, verify_trajectories
from lbcs_jax.sweep_config import build_inputs, read_toml, validate_config

TOLERANCES = (1e-6, 1e-3)
"""verify_atol values (m) at which the parting is reported."""


def check_sample(x0, params, t1: float, s: Settings) -> dict:
    """One sample: its run, its partner's and where they part (s; NaN: never) at each of :data:`TOLERANCES`."""
    sb = verification_partner(s)
    t = time.perf_counter()
    a = lb.simulate(x0, params, t1, settings=s)
    b = lb.simulate(x0, params, t1, settings=sb)
    jax.block_until_ready(b)
    checked = {atol: verify_trajectories(a, b, params, s._replace(verify_atol=atol), sb) for atol in TOLERANCES}
    return {
        "label": a.label,
        "partner_label": b.label,
        "steps": int(a.num_steps),
        "partner_steps": int(b.num_steps),
        "distance": float(a.final_distance),
        "partner_distance": float(b.final_distance),
        "parted_at": {atol: float(v.parted_at) for atol, v in checked.items()},
        "L_parted_at": float(checked[TOLERANCES[0]].L_parted_at),
        "wall_s": time.perf_counter() - t,
    }


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="a lbcs sweep config (TOML)")
    ap.add_argument("--n", type=int, default=8, help="samples to draw (default %(default)d)")
    ap.add_argument("--t1", type=float, default=None, help="horizon, s (default: the config's)")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    cfg = read_toml(args.config)
    cfg["n"] = args.n
    if args.t1 is not None:
        cfg["t1"] = args.t1
    cfg = validate_config(cfg)
    sc, _, _, x0s, pb = build_inputs(cfg)
    if cfg["gains"]:
        raise SystemExit("error: configs with sampled gains are not supported here")
    s = cfg["settings"]  # a validated config holds its Settings
    rows = []
    for j in range(x0s.shape[0]):
        r = check_sample(x0s[j], sc.params, cfg["t1"], s)
        parts = ", ".join(f"{atol:g} m: {t:.4g} s" for atol, t in r["parted_at"].items())
        print(
            f"{j}: {r['label']} ({r['partner_label']}), {r['steps']} ({r['partner_steps']}) steps, "
            f"{r['distance']:.2e} ({r['partner_distance']:.2e}) m at t1, parted at {parts}, "
            f"L at {r['L_parted_at']:.4g} s; {r['wall_s']:.0f} s",
            flush=True,
        )
        rows.append(r)
    return rows


if __name__ == "__main__":
    main()
