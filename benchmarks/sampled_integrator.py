"""How to integrate the plant between controller samples (lbcs_jax.sampled): the measurement behind
``DEFAULT_METHOD`` and ``DEFAULT_SUBSTEPS``.

Between samples the input is held, so the plant (eq. 6 with a constant input, a smooth wind and gust
force) is smooth and non-stiff; each period is integrated by a fixed-step explicit Runge–Kutta method.
This script runs each candidate (method, substeps per period) on three workloads and compares it with
RK4 at 64 substeps per period (the reference): the largest position and angle differences over the
saved states, the label, the violation time, and the wall time of one run after compilation. The
candidate's error must sit far below the zero-order-hold effect it models (the difference between
the sampled and the continuous loop, also printed) for the sampled-data results to mean anything.

    python benchmarks/sampled_integrator.py        # writes benchmarks/sampled_integrator.json
"""

import json
import platform
import time
from pathlib import Path

import numpy as np

import lbcs_jax as lb
from lbcs_jax.sampled import simulate_implemented

OUT = Path(__file__).with_suffix(".json")
CANDIDATES = [("euler", 1), ("euler", 4), ("midpoint", 1), ("midpoint", 2), ("rk4", 1), ("rk4", 2), ("rk4", 4)]
REFERENCE = ("rk4", 64)
SETTINGS = lb.Settings(n_save=101)


def workloads():
    p = lb.scenario(1).params
    benign = np.array([0.5, -0.3, 84.0, 0.1, -0.1, 0.05, 0.1, 0.0, 0.2, 0.0, 0.0, 0.0])
    hover = np.zeros(12)
    hover[2] = 85.0
    I = lb.Implementation
    return {
        "benign start, 1 kHz, ideal plant, 1 s": (benign, p, 1.0, I(control_rate_hz=1000.0)),
        "benign start, 1 kHz, T/W 2, mass +10 %, wind 2 N, gusts 1 N to 5 Hz, 1 s": (
            benign,
            p,
            1.0,
            I(
                control_rate_hz=1000.0,
                thrust_to_weight=2.0,
                m_factor=1.1,
                wind=(2.0, 0.0, 0.0),
                gust_amplitude=1.0,
                gust_bandwidth_hz=5.0,
            ),
        ),
        "hover at the target, 500 Hz, T/W 2, gusts 2 N to 5 Hz, noise 1e-3, 2 s": (
            hover,
            p,
            2.0,
            I(
                control_rate_hz=500.0,
                thrust_to_weight=2.0,
                gust_amplitude=2.0,
                gust_bandwidth_hz=5.0,
                noise_std=(1e-3,) * 12,
                seed=3,
            ),
        ),
    }


def run(x0, p, t1, imp, method, substeps):
    r = simulate_implemented(x0, p, t1, implementation=imp, settings=SETTINGS, method=method, substeps=substeps)
    r.xs.block_until_ready()
    t = time.perf_counter()
    r = simulate_implemented(x0, p, t1, implementation=imp, settings=SETTINGS, method=method, substeps=substeps)
    r.xs.block_until_ready()
    return r, time.perf_counter() - t


def differences(a, b):
    both = np.asarray(a.valid) & np.asarray(b.valid)
    xa, xb = np.asarray(a.xs)[both], np.asarray(b.xs)[both]
    end = np.abs(np.asarray(a.x_end) - np.asarray(b.x_end))
    return {
        "max_position_diff_m": float(np.max(np.abs(xa[:, 0:3] - xb[:, 0:3]))),
        "max_angle_diff_rad": float(np.max(np.abs(xa[:, 3:6] - xb[:, 3:6]))),
        "end_position_diff_m": float(np.max(end[0:3])),
        "end_velocity_diff": float(np.max(end[6:12])),
    }


def main():
    rows = []
    for name, (x0, p, t1, imp) in workloads().items():
        ref, _ = run(x0, p, t1, imp, *REFERENCE)
        cont = lb.simulate(
            x0, p, t1, settings=lb.Settings(formulation="natural", solver="tsit5", rtol=1e-12, atol=1e-14, n_save=2)
        )
        zoh = float(np.max(np.abs(np.asarray(ref.x_end[0:3]) - np.asarray(cont.x_end[0:3]))))
        print(f"\n{name}: reference {ref}; |sampled − continuous| at the end = {zoh:.2e} m")
        for method, n in CANDIDATES:
            r, wall = run(x0, p, t1, imp, method, n)
            d = differences(r, ref)
            row = {
                "workload": name,
                "method": method,
                "substeps": n,
                **d,
                "label": r.label,
                "reference_label": ref.label,
                "violation_time_diff_s": None
                if r.violation is None or ref.violation is None
                else abs(r.violation[0] - ref.violation[0]),
                "sampled_minus_continuous_end_m": zoh,
                "wall_s": wall,
            }
            rows.append(row)
            print(
                f"  {method:8s} ×{n}: position {d['max_position_diff_m']:.1e} m, angle {d['max_angle_diff_rad']:.1e} "
                f"rad, {r.label}, {wall * 1e3:.1f} ms"
            )
    OUT.write_text(
        json.dumps(
            {"machine": platform.processor() or platform.machine(), "reference": REFERENCE, "rows": rows}, indent=1
        )
        + "\n"
    )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
