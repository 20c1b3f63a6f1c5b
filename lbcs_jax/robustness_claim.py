"""The paper's robustness claim, tested as the controller would be flown (issue 36, item 4).

The paper calls its control laws robust: "the results are presented to verify the effectiveness and
the superiority of the proposed robust control laws" (section I) and "To show the effectiveness,
robustness and the simplicity of the proposed control laws, the first scenario exhibits a vertical
take-off maneuver for the quadrotor from an initial position to its target configuration"
(section VI-A). It names the uncertainties it means in section I: "parametric perturbations, noise
and wind gusts". Its own simulations are of the ideal loop only.

:func:`claim_robust_as_flown` runs scenario n through :func:`lbcs_jax.sampled.simulate_implemented`
under :data:`ROBUSTNESS_CONDITIONS` — each effect alone on top of the sampled loop, so that the
reader sees which one breaks it, and all of them together — and decides the claim from those runs
(:func:`robustness_verdict`). What the paper guarantees and the row checks: the angle and velocity
constraints hold (Theorem 2: the solution stays in D(L)) and the vehicle gets to the target.
"""

import time
from typing import NamedTuple

import jax
import numpy as np

from .implementation import Implementation
from .params import scenario
from .sampled import simulate_implemented
from .simulate import Settings


class RobustnessConditions(NamedTuple):
    """The stated, realistic conditions of the robustness row; the defaults are :data:`ROBUSTNESS_CONDITIONS`.

    Attributes:
        control_rate_hz: rate of eq. (30) on the sampled state, zero-order hold, Hz (500: a common
            flight-controller attitude loop rate).
        delay_periods: 0 or 1 period of computation delay (0: eq. (30) costs microseconds, far below
            the 2 ms period; the generous choice for the claim).
        thrust_to_weight: 4 K_F Ω_max² / (m g) of the plant (2: a typical camera/transport quadrotor).
        mass_error: the plant's mass is the controller's × (1 ± mass_error), both signs run (0.10).
        wind_speed_mps: steady wind speed, m/s (2: a light breeze).
        wind_direction: earth-frame direction of the wind force (normalised), (1, 0, 0): a side wind.
        air_density: ρ, kg/m³ (1.225: sea level, 15 °C).
        drag_area_m2: C_d·A of the vehicle, m² (0.1: C_d ≈ 1 on a ≈ 0.1 m² frontal area of a 2 kg,
            0.4 m quadrotor with its rotors).
        t1: horizon of each run, s (120: past the reach deadline of both scenarios,
            :func:`reach_deadline`, 99 s and 97.9 s; a run stops at its first violation).
        n_save: saved states per run (1201: a 0.1 s grid, finer than r_τ at the 1 m/s speed bound).
    """

    control_rate_hz: float = 500.0
    delay_periods: int = 0
    thrust_to_weight: float = 2.0
    mass_error: float = 0.10
    wind_speed_mps: float = 2.0
    wind_direction: tuple = (1.0, 0.0, 0.0)
    air_density: float = 1.225
    drag_area_m2: float = 0.1
    t1: float = 120.0
    n_save: int = 1201


ROBUSTNESS_CONDITIONS = RobustnessConditions()
"""500 Hz zero-order hold without delay, thrust-to-weight 2, plant mass ±10 %, a 2 m/s side wind
(0.245 N by :func:`wind_force`), 120 s per run."""

REACH_RTOL = 0.1
"""The reach deadline's slack over the later of the paper's t_τ and the earliest arrival the bounds allow."""

PAPER_REACH_TIME = {1: 90.0, 2: 70.0}
"""t_τ claimed in the paper (Fig. 5 caption: hovering from t = 90; section VI-B: t_τ = 70)."""


def reach_time_lower_bound(sc, r_tau: float) -> float:
    """Earliest arrival within r_τ that the velocity limits allow: each axis needs |Δ_i| − r_τ at ≤ vmax_i."""
    delta = np.abs(np.asarray(sc.params.target.tau) - np.asarray(sc.x0[:3]))
    return float(np.max((delta - r_tau) / np.asarray(sc.params.limits.vel_max[:3])))


CONSTRAINT_UNITS = {"phi": "rad", "theta": "rad", "psi": "rad", "v": "m/s", "w": "m/s", "u": "m/s"}
CONSTRAINT_UNITS |= {"q": "rad/s", "p": "rad/s", "r": "rad/s"}


def wind_force(cond: RobustnessConditions = ROBUSTNESS_CONDITIONS) -> np.ndarray:
    """The constant force (N, earth frame, (3,)) of a steady wind on the hovering vehicle:
    F = ½ ρ C_d A v² along ``wind_direction`` (0.245 N for the defaults). The paper's own linear drag
    κ1..3 = 0.01 N s/m would give κ·v = 0.02 N, an order of magnitude below measured quadrotor drag."""
    d = np.asarray(cond.wind_direction, float)
    return 0.5 * cond.air_density * cond.drag_area_m2 * cond.wind_speed_mps**2 * d / np.linalg.norm(d)


def robustness_cases(cond: RobustnessConditions = ROBUSTNESS_CONDITIONS) -> dict:
    """name → (description, :class:`~lbcs_jax.Implementation`): the sampled loop alone, each effect alone
    on top of it, and all effects together with either sign of the mass error."""
    base = {"control_rate_hz": cond.control_rate_hz, "delay_periods": cond.delay_periods}
    rate = f"{cond.control_rate_hz:g} Hz ZOH" + (", 1 period delay" if cond.delay_periods else "")
    tw = {"thrust_to_weight": cond.thrust_to_weight}
    wind = {"wind": tuple(float(f) for f in wind_force(cond))}
    up, down = {"m_factor": 1.0 + cond.mass_error}, {"m_factor": 1.0 - cond.mass_error}
    e = f"{cond.mass_error:.0%}"
    w = f"{cond.wind_speed_mps:g} m/s wind ({float(np.linalg.norm(wind_force(cond))):.3g} N)"
    spec = {
        "sampled": (rate, {}),
        "rotor_limits": (f"{rate}, T/W {cond.thrust_to_weight:g}", tw),
        "mass_plus": (f"{rate}, mass +{e}", up),
        "mass_minus": (f"{rate}, mass −{e}", down),
        "wind": (f"{rate}, {w}", wind),
        "all_mass_plus": (f"all: {rate}, T/W {cond.thrust_to_weight:g}, mass +{e}, {w}", tw | up | wind),
        "all_mass_minus": (f"all: {rate}, T/W {cond.thrust_to_weight:g}, mass −{e}, {w}", tw | down | wind),
    }
    return {k: (text, Implementation(**base, **extra)) for k, (text, extra) in spec.items()}


def reach_deadline(n: int, sc=None) -> float:
    """Time by which scenario ``n``'s vehicle must be within r_τ for the row to count it as reaching:
    (1 + :data:`REACH_RTOL`) × the later of the paper's t_τ and the earliest arrival the velocity bounds
    allow (each axis covering |τ_i − x0_i| − r_τ at vmax_i): 99 s in scenario 1, 97.9 s in scenario 2."""
    sc = scenario(n) if sc is None else sc
    t_min = reach_time_lower_bound(sc, float(sc.params.target.radius))
    return (1.0 + REACH_RTOL) * max(PAPER_REACH_TIME[n], t_min)


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def measure_case(run, tau, r_tau: float) -> dict:
    """The numbers of one implemented run (an :class:`~lbcs_jax.sampled.ImplementedRun`, or anything
    with its ``label``, ``violation``, ``saturation_fraction``, ``t_end``, ``final_distance``, ``ts``,
    ``xs`` and ``valid``), strict-JSON ready (non-finite numbers as ``None``)."""
    v = np.asarray(run.valid, bool)
    ts, xs = np.asarray(run.ts, float)[v], np.asarray(run.xs, float)[v]
    d = np.linalg.norm(xs[:, 0:3] - np.asarray(tau, float), axis=1) if len(ts) else np.array([np.nan])
    inside = np.nonzero(d <= r_tau)[0]
    viol = run.violation
    return {
        "label": str(run.label),
        "violation_time_s": None if viol is None else _num(viol[0]),
        "violation_constraint": None if viol is None else viol[1],
        "violation_excess": None if viol is None else _num(viol[2]),
        "saturation_fraction": _num(run.saturation_fraction),
        "t_end_s": _num(run.t_end),
        "final_distance_m": _num(run.final_distance),
        "min_distance_m": _num(np.min(d)) if np.all(np.isfinite(d)) else None,
        "t_first_inside_s": float(ts[inside[0]]) if len(inside) else None,
    }


def robustness_verdict(cases: dict, deadline_s: float) -> tuple[str, str]:
    """The verdict of the robustness row from its cases (name → :func:`measure_case` dict) and why.

    Every case is one of the stated conditions, so one failing case decides:

    - ``contradicted``: some case is labelled ``violated`` with a finite violation time (the state left
      D(L), which Theorem 2 guarantees it never does); or some case ran to a ``t_end`` at or past
      ``deadline_s`` (:func:`reach_deadline`), finite and within its bounds, without ever being within r_τ
      of the target.
    - ``unresolved``: no case contradicts the claim, but some case is not decided — labelled ``nonfinite``,
      a non-finite number in it, a ``violated`` label without a finite time, or a run that ended before
      the deadline without reaching the target (too short a horizon to tell).
    - ``reproduced``: every case is finite, never violates and is within r_τ at some saved time.
    """
    why_bad, why_open = [], []
    for name, c in cases.items():
        if c["label"] == "violated" and c["violation_time_s"] is not None:
            why_bad.append(f"{name} violates {c['violation_constraint']} at {c['violation_time_s']:.3g} s")
        elif c["label"] in ("violated", "nonfinite") or c["t_end_s"] is None or c["final_distance_m"] is None:
            why_open.append(f"{name} is {c['label']} without finite numbers")
        elif c["t_first_inside_s"] is None:
            if c["t_end_s"] >= deadline_s:
                why_bad.append(f"{name} is not within r_τ by t = {c['t_end_s']:.4g} s ≥ {deadline_s:.4g} s")
            else:
                why_open.append(f"{name} ends at {c['t_end_s']:.4g} s, before the {deadline_s:.4g} s deadline")
    if why_bad:
        return "contradicted", "; ".join(why_bad)
    if why_open:
        return "unresolved", "; ".join(why_open)
    return "reproduced", "every case keeps the constraints and reaches the target"


def _case_sentence(text: str, c: dict) -> str:
    if c["violation_time_s"] is not None:
        unit = CONSTRAINT_UNITS.get(c["violation_constraint"], "")
        head = f"violated ({c['violation_constraint']}) at {c['violation_time_s']:.3g} s"
        head += f" by {c['violation_excess']:.3g} {unit}"
    else:
        head = f"{c['label']} at {c['t_end_s']:.4g} s" if c["t_end_s"] is not None else c["label"]
        head += "" if c["t_first_inside_s"] is None else f", within r_τ from {c['t_first_inside_s']:.4g} s"
    sat = c["saturation_fraction"]
    dist = c["final_distance_m"]
    tail = f"rotors saturated {sat:.0%} of periods" if sat else "no rotor saturation"
    return f"{text}: {head}, {tail}, {'n/a' if dist is None else f'{dist:.3g}'} m from the target"


def claim_robust_as_flown(n: int, conditions: RobustnessConditions = ROBUSTNESS_CONDITIONS, *, runner=None) -> dict:
    """The ``robust_as_flown`` row of scenario ``n``: the paper's robust control laws, flown under
    ``conditions`` (:func:`robustness_cases`), decided by :func:`robustness_verdict`.

    Args:
        n: scenario number (1 or 2), with the default angle limits.
        conditions: :class:`RobustnessConditions` (default :data:`ROBUSTNESS_CONDITIONS`).
        runner: ``runner(x0, params, t1, implementation, settings)`` → an implemented run (default
            :func:`~lbcs_jax.sampled.simulate_implemented`); tests pass hand-built runs through it.

    Returns:
        A claims row {key, claim, where, measured, verdict, evidence}; ``measured`` holds the conditions,
        the wind force, the reach deadline, the wall time and per case its description and numbers.
    """
    sc = scenario(n)
    settings = Settings(n_save=int(conditions.n_save))
    if runner is None:

        def runner(x0, params, t1, imp, s):
            return simulate_implemented(x0, params, t1, implementation=imp, settings=s)

    r_tau = float(sc.params.target.radius)
    deadline = reach_deadline(n, sc)
    t = time.perf_counter()
    cases, texts = {}, {}
    for name, (text, imp) in robustness_cases(conditions).items():
        run = runner(sc.x0, sc.params, float(conditions.t1), imp, settings)
        jax.block_until_ready(run)
        cases[name] = dict(measure_case(run, sc.params.target.tau, r_tau), description=text)
        texts[name] = text
    wall = time.perf_counter() - t
    verdict, why = robustness_verdict(cases, deadline)
    cond = conditions._asdict() | {"wind_direction": [float(v) for v in conditions.wind_direction]}
    measured = {
        "conditions": cond,
        "wind_force_N": [float(v) for v in wind_force(conditions)],
        "reach_deadline_s": deadline,
        "wall_s": wall,
        "cases": cases,
    }
    evidence = f"{verdict}: {why}. " + "; ".join(_case_sentence(texts[k], c) for k, c in cases.items())
    evidence += f" (scenario {n}, horizon {conditions.t1:g} s, a run stops at its first violation)."
    return {
        "key": "robust_as_flown",
        "claim": (
            "robust control laws, flown: “the proposed robust control laws” (section I); “To show the "
            "effectiveness, robustness and the simplicity of the proposed control laws, the first scenario "
            "exhibits a vertical take-off maneuver … from an initial position to its target configuration” "
            "(section VI-A)"
        ),
        "where": "sections I, VI-A; Theorem 2 (constraints), under the uncertainties of section I",
        "measured": measured,
        "verdict": verdict,
        "evidence": evidence,
    }
