"""The disturbance certificates of lbcs_jax.robust_certify against the implemented loop.

Table 1, started at rest on the target with roll = pitch = 0.05 rad (so that U1x, U1y of eq. (30)
are defined), 2 kHz zero-order hold, no rotor limits, a constant wind. For lateral winds (x): the
certified hold time (wind_hold_time) against the simulated violation time over 60 s at 2 kHz and
32 kHz (the 2 kHz hold anti-damps the lateral oscillator: docs/certificates.md); the largest
wind that survives the first velocity peak (0.2 s) and the whole 60 s, by bisection; the steady
offset. For vertical winds (z): the same critical wind (the certificate is isotropic) against the
simulated threshold over 3 s. Writes studies/data/robust_bounds.json.

Run: PYTHONPATH=. python studies/robust_bounds.py
"""

import json
import pathlib

import jax.numpy as jnp
import numpy as np

import lbcs_jax as lb
from lbcs_jax.certify import barrier_floor
from lbcs_jax.robust_certify import critical_wind, steady_offset, wind_hold_time

OUT = pathlib.Path(__file__).parent / "data" / "robust_bounds.json"
RATE = 2000.0
FAST = 32000.0
"""Near the continuous loop for the lateral channel: the hold's anti-damping ≈ k·h/2 is below δ1 here."""


def run(x0, params, wind, t1, rate=RATE):
    r = lb.simulate_implemented(x0, params, t1, implementation=lb.Implementation(control_rate_hz=rate, wind=wind))
    vt = float(r.violation_time)
    return {"label": r.label, "violation_time": None if np.isnan(vt) else vt, "max_L_rise": float(r.max_L_rise)}


def threshold(x0, params, axis, t1, lo, hi, iters=14):
    """Largest wind (N) along ``axis`` with no violation over [0, t1], by bisection in [lo, hi]."""
    e = np.eye(3)[axis]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if run(x0, params, tuple(mid * e), t1)["label"] == "violated":
            hi = mid
        else:
            lo = mid
    return lo, hi


def main():
    params = lb.scenario(1).params
    x0 = jnp.concatenate([params.target.tau, jnp.array([0.05, 0.05, 0.0]), jnp.zeros(6)])
    k = 1.0 + float(barrier_floor(params))
    crit = float(critical_wind(x0, params, jnp.array([1.0, 0.0, 0.0])))
    rows = []
    for W in (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 51.0, 55.0):
        xw = steady_offset(params, jnp.array([W, 0.0, 0.0]))
        rows.append(
            {
                "wind_N": W,
                "certified_hold_s": float(wind_hold_time(x0, params, jnp.array([W, 0.0, 0.0]))),
                "steady_offset_x_m": float(xw[0] - params.target.tau[0]),
                "linear_offset_x_m": W / float(params.physical.m) / (3.0 + k - 1.0),
                **run(x0, params, (W, 0.0, 0.0), 60.0),
                "at_32kHz": run(x0, params, (W, 0.0, 0.0), 60.0, FAST),
            }
        )
        print(rows[-1], flush=True)
    out = {
        "setup": "Table 1, x0 = target at rest, roll = pitch = 0.05 rad; 2 kHz ZOH, no rotor limits, RK4 1 step/period",
        "k_equals_1_plus_B_min": k,
        "critical_wind_N": crit,
        "critical_wind_formula_N": float(params.physical.m) * np.sqrt(k),
        "linear_first_peak_wind_N": float(params.physical.m) * np.sqrt(k + 2.0),
        "zoh_neutral_rate_x_Hz": (k + 2.0) / (2.0 * float(params.gains.delta[0])),
        "lateral_rows": rows,
        "lateral_threshold_first_peak_0p2s_N": threshold(x0, params, 0, 0.2, 20.0, 60.0),
        "lateral_threshold_60s_N": threshold(x0, params, 0, 60.0, 1.0, 30.0),
        "vertical_threshold_3s_N": threshold(x0, params, 2, 3.0, 50.0, 4000.0),
    }
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k_: v for k_, v in out.items() if k_ != "lateral_rows"}, indent=1))


if __name__ == "__main__":
    main()
