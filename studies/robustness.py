"""Robustness of eq. (30) as it would fly (issue 36, items 3-4): violation and reach fractions, with
Wilson intervals, against control rate and against thrust-to-weight, for the Table 1 gains and a tuned δ.

Conditions (every point): starts uniform in ±2 m around τ in x, y, z, at rest and level; the plant's
mass ±10 % of the controller's (uniform per sample); a 2 m/s wind along x as the drag force
½ρC_dA·|v|·v with ½ρC_dA = 0.06125 kg/m (0.245 N); per-sample noise/gust seeds (none switched on).
The rate curve holds thrust-to-weight 2; the thrust-to-weight curve holds 500 Hz. All points of both
gain sets run as one sweep_implemented call (one compilation: per-sample implementations and params).

    python studies/robustness.py [--quick] [--n N] [--t1 T] [--doc docs/studies/robustness.md]
                                 [--json studies/data/robustness.json]

Default: n = 12 per point, t1 = 3 s (a few minutes on 2 cores); --quick: n = 2, t1 = 0.1 s, three points
per curve (seconds, for the tests).
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import lbcs_jax as lb  # noqa: E402
from lbcs_jax.implemented_sweep import (  # noqa: E402
    implemented_summary,
    sample_seeds,
    stack_implementations,
    sweep_implemented,  # noqa: E402
)
from lbcs_jax.plotting import plot_robustness_curves  # noqa: E402
from lbcs_jax.store import jsonable, provenance  # noqa: E402

FINDINGS = (
    "Under rotor limits every sample of both gain sets violates, at every rate from 100 to 2000 Hz and every "
    "thrust-to-weight from 1.5 to 50, always first through the vertical speed bound (u, the bound on "
    "ż) within about 0.1 s; none reaches r_τ safely or settles, and the rotors are clipped in most control "
    'periods. This is the single-run finding of docs/paper-notes.md ("The implemented loop") at sweep '
    "scale: near a level attitude eq. (30)'s U1x, U1y divide by a vanishing attitude factor, the rotor map "
    "spends the thrust on that huge sideways request, U1z is starved and the vehicle sinks through its "
    "vertical speed bound. A faster rate or more thrust does not help (more thrust lets the sideways command "
    "through sooner: the violation comes earlier), and the tuned δ does not either: the failure is in the "
    "structure of eq. (30) under one thrust budget, not in the gains. So at these conditions the paper's "
    "robustness claim does not hold for the implemented loop; a test of it needs a thrust allocation that "
    "keeps U1z (e.g. clip the lateral request first), which is not the paper's law. The intervals are "
    "Wilson 95 % over 12 samples per point ([0.76, 1] for 12/12)."
)
TUNED_DELTA = (746.4, 337.2, 735.8, 2.686, 1.923, 3.063)  # docs/studies/tuning.md, "Tuning run", best
DRAG = 0.5 * 1.225 * 1.0 * 0.1  # ½ρC_dA, kg/m: air at sea level, C_d = 1, frontal area 0.1 m²
WIND_SPEED = 2.0  # m/s along x
RATES = (100, 250, 500, 1000, 2000)
TWS = (1.5, 2.0, 4.0, 10.0, 50.0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--t1", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--doc", default=str(ROOT / "docs" / "studies" / "robustness.md"))
    ap.add_argument("--json", default=str(ROOT / "studies" / "data" / "robustness.json"))
    a = ap.parse_args(argv)
    n = a.n or (2 if a.quick else 12)
    t1 = a.t1 or (0.1 if a.quick else 3.0)
    rates, tws = (RATES[:3], TWS[1:4]) if a.quick else (RATES, TWS)
    sets = {"Table 1": lb.scenario(1).params, "tuned δ": lb.scenario(1, delta=TUNED_DELTA).params}
    points = [("control_rate_hz", r, 2.0, r) for r in rates] + [("thrust_to_weight", 500.0, tw, tw) for tw in tws]
    rng = np.random.default_rng(a.seed)
    tau = np.asarray(lb.scenario(1).params.target.tau)
    x0 = np.zeros((n, 12))
    x0[:, :3] = tau + rng.uniform(-2, 2, (n, 3))
    mass = rng.uniform(0.9, 1.1, n)
    wind = (DRAG * WIND_SPEED * WIND_SPEED, 0.0, 0.0)
    imps, params, index = [], [], []
    seeds = sample_seeds(a.seed, n)
    for s_name, p in sets.items():
        for axis, rate, tw, xval in points:
            for i in range(n):  # the same starts, masses and seeds at every point (paired comparisons)
                imps.append(
                    lb.Implementation(
                        control_rate_hz=rate, thrust_to_weight=tw, m_factor=mass[i], wind=wind, seed=int(seeds[i])
                    )
                )
                params.append(p)
                index.append((s_name, axis, xval))
    x0s = np.tile(x0, (len(sets) * len(points), 1))
    pb = jax.tree.map(lambda *v: np.stack([np.asarray(x) for x in v]), *params)
    t = time.perf_counter()
    rows = sweep_implemented(
        x0s, pb, t1, implementation=stack_implementations(imps), settings=lb.Settings(n_save=51), chunk_size=64
    )
    wall = time.perf_counter() - t
    curves: dict = {}
    for s_name in sets:
        for axis in ("control_rate_hz", "thrust_to_weight"):
            xs = rates if axis == "control_rate_hz" else tws
            c = curves.setdefault(s_name, {}).setdefault(axis, {"x": list(xs), "violation": [], "reach": []})
            c.update(summaries=[], by_constraint=[], saturation=[], settle=[], violation_time=[])
            for xv in xs:
                m = np.array([ix == (s_name, axis, xv) for ix in index])
                s = implemented_summary({k: v[m] for k, v in rows.items() if k != "wall_time_s"})
                c["violation"].append(s["violation"]["overall"])
                c["reach"].append(s["reach"])
                c["settle"].append(s["settle"])
                c["saturation"].append(s["saturation"])
                c["violation_time"].append(s["violation_time"])
                c["by_constraint"].append({k: v["k"] for k, v in s["violation"]["by_constraint"].items() if v["k"]})
            del c["summaries"]
    payload = {
        "script": "studies/robustness.py",
        "argv": sys.argv[1:] if argv is None else list(argv),
        "conditions": {
            "n_per_point": n,
            "t1_s": t1,
            "starts": "uniform in ±2 m around tau (x, y, z), at rest, level",
            "m_factor": "uniform [0.9, 1.1] per sample",
            "wind_force_N": list(wind),
            "wind": f"{WIND_SPEED} m/s along x, drag 0.5*rho*C_d*A = {DRAG:.5g} kg/m",
            "rate_curve_thrust_to_weight": 2.0,
            "thrust_to_weight_curve_rate_hz": 500.0,
            "tuned_delta": list(TUNED_DELTA),
            "n_save": 51,
        },
        "curves": curves,
        "wall_time_s": wall,
        "n_samples": int(len(x0s)),
        "provenance": provenance(),
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(jsonable(payload), indent=1) + "\n")
    doc = Path(a.doc)
    doc.parent.mkdir(parents=True, exist_ok=True)
    fig = plot_robustness_curves(curves, title=f"as it would fly: n = {n} per point, t1 = {t1} s")
    fig.savefig(doc.parent / "robustness_curves.png", dpi=100)
    doc.write_text(render(payload, a.json))
    print(f"{len(x0s)} samples in {wall:.1f} s; wrote {a.json}, {doc}")
    return payload


def _f(a) -> str:
    return "n/a" if a["fraction"] is None else f"{a['fraction']:.2f} [{a['ci_low']:.2f}, {a['ci_high']:.2f}]"


def render(p: dict, json_path) -> str:
    c = p["conditions"]
    try:
        rel = Path(json_path).resolve().relative_to(ROOT)
    except ValueError:
        rel = Path(json_path).name
    lines = [
        "# Robustness: eq. (30) as it would fly",
        "",
        f"Generated by `python studies/robustness.py` ({p['n_samples']} sampled runs in {p['wall_time_s']:.0f} s); "
        f"numbers in [`{rel}`](../../{rel}).",
        "",
        f"Conditions at every point: {c['n_per_point']} starts {c['starts']}, horizon {c['t1_s']} s; the plant's mass "
        f"{c['m_factor']}; wind {c['wind']} (force {c['wind_force_N'][0]:.3f} N along x, the vehicle's own airspeed "
        "neglected); rotors through eq. (4), each Ω² clipped at Ω_max from the thrust-to-weight ratio. The rate "
        f"curve holds thrust-to-weight {c['rate_curve_thrust_to_weight']:g}; the thrust-to-weight curve holds "
        f"{c['thrust_to_weight_curve_rate_hz']:g} Hz. Gain sets: Table 1, and the tuned δ = {tuple(c['tuned_delta'])} "
        "of [tuning.md](tuning.md). The same starts, masses and seeds at every point. Fractions are over the "
        "resolved samples with Wilson 95 % intervals; *reached* = within r_τ at a saved time and never violated "
        "(`lbcs_jax.implemented_sweep.implemented_summary`).",
        "",
        "![curves](robustness_curves.png)",
        "",
    ]
    for s_name, cs in p["curves"].items():
        for axis, cv in cs.items():
            lines += [
                f"## {s_name}: against {'control rate (Hz)' if axis == 'control_rate_hz' else 'thrust-to-weight'}",
                "",
                "| x | violated | first bound crossed | median violation time (s) | reached safely | settled | "
                "rotors saturated (mean fraction of periods) |",
                "|---:|---|---|---:|---|---|---:|",
            ]
            for i, x in enumerate(cv["x"]):
                vt = cv["violation_time"][i]["median"]
                lines.append(
                    f"| {x:g} | {_f(cv['violation'][i])} | "
                    f"{', '.join(f'{k} {v}' for k, v in cv['by_constraint'][i].items()) or '-'} | "
                    f"{'-' if vt is None else f'{vt:.3f}'} | {_f(cv['reach'][i])} | {_f(cv['settle'][i])} | "
                    f"{cv['saturation'][i]['mean']:.2f} |"
                )
            lines.append("")
    lines += ["## What it means", "", FINDINGS, ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
