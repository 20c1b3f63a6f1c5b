"""Tuning δ for robustness through the implemented loop: Table 1 against the tuned gains.

Two cases, both at the robustness row's conditions (lbcs_jax.robustness_claim.ROBUSTNESS_CONDITIONS: 500 Hz
zero-order hold, plant mass ±10 %, a 2 m/s side wind of 0.245 N): ``no_rotor_limits`` (unbounded virtual
inputs) and ``rotor_limits`` (eq. (4) with thrust-to-weight 2). In each, lbcs_jax.tune_robust tunes δ
(or ``--groups``; Adam, learning rate 0.3, ``--steps`` updates) on training starts ×
``sample_implementations(4, seed=0)``, and both gain sets are then evaluated on held-out starts ×
``sample_implementations(6, seed=1)``
(violation fraction, worst robust margin, earliest violation). Starts: 1 m from τ along ±x, ±y (training)
or uniform in ±1 m per axis (held out, seeded), rolled and pitched 0.2 rad (held out: uniform ±0.2 rad),
at rest.

    python studies/robust_tune.py [--steps N] [--t1 T] [--groups xi,gamma,delta] [--cases no_rotor_limits]
                                  [--json studies/data/robust_tune.json]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import lbcs_jax as lb  # noqa: E402
from lbcs_jax.robust_tune import evaluate_robust, sample_implementations  # noqa: E402
from lbcs_jax.store import atomic_write_text, jsonable, provenance  # noqa: E402
from lbcs_jax.tune import make_optimizer  # noqa: E402

KEYS = ("loss", "worst_margin", "soft_margin", "n_runs", "n_violated", "violation_fraction", "earliest_violation_s")


def starts(tau, offsets, tilts):
    x0s = np.zeros((len(offsets), 12))
    x0s[:, :3] = np.asarray(tau) + np.asarray(offsets)
    x0s[:, 3:5] = tilts
    return x0s


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--t1", type=float, default=3.0)
    ap.add_argument("--n-val", type=int, default=6)
    ap.add_argument("--groups", default="delta", help="comma-separated gain groups (delta; xi,gamma,delta)")
    ap.add_argument("--cases", default="no_rotor_limits,rotor_limits")
    ap.add_argument("--json", default=str(ROOT / "studies" / "data" / "robust_tune.json"))
    a = ap.parse_args(argv)
    params = lb.scenario(1).params
    tau = np.asarray(params.target.tau)
    train = starts(tau, [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)], 0.2)
    rng = np.random.default_rng(1)
    val = starts(tau, rng.uniform(-1, 1, (a.n_val, 3)), rng.uniform(-0.2, 0.2, (a.n_val, 2)))
    out = {"t1_s": a.t1, "steps": a.steps, "learning_rate": 0.3, "train_starts": train, "val_starts": val}
    cases = {}
    groups = tuple(a.groups.split(","))
    out["groups"] = groups
    for name, limits in (("no_rotor_limits", False), ("rotor_limits", True)):
        if name not in a.cases.split(","):
            continue
        t = time.perf_counter()
        imps = sample_implementations(4, seed=0, rotor_limits=limits)
        val_imps = sample_implementations(6, seed=1, rotor_limits=limits)
        res = lb.tune_robust(
            params,
            train,
            a.t1,
            implementations=imps,
            steps=a.steps,
            optimizer=make_optimizer(learning_rate=0.3),
            groups=groups,
            progress=False,
        )
        rows = [
            {k: r[k] for k in ("step", "loss", "worst_margin", "n_violated", "earliest_violation_s")}
            for r in res.history
        ]
        ev = {}
        for which, p in (("table1", params), ("tuned", res.best_params)):
            e = evaluate_robust(p, val, a.t1, val_imps)
            ev[which] = {k: e[k] for k in KEYS} | {"outcome": e["outcome"]}
        cases[name] = {
            "implementations": {
                "m_factor": imps.m_factor,
                "wind_N": imps.wind,
                "thrust_to_weight": imps.thrust_to_weight,
            },
            "tuned_gains": res.gains("best"),
            "best_step": res.best_step,
            "stopped": res.stopped,
            "history": rows,
            "held_out": ev,
            "wall_s": time.perf_counter() - t,
        }
        print(name, res, {w: {k: ev[w][k] for k in KEYS} for w in ev}, flush=True)
    out["cases"] = cases
    out["provenance"] = provenance()
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.json, json.dumps(jsonable(out), indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
