"""Reproduce the paper's simulations and turn its claims into measured verdicts.

:func:`reproduce` runs scenarios 1 and 2 with the faithful formulation (:func:`run_scenario`), writes the
trajectories, figures analogous to the paper's Figs. 5–18 and a claims table
(``claims.md``, ``claims.json``), and repeats the verdicts over several choices of the
angle limits (φmax, θmax, ψmax), which the paper does not give.

The claims and their verdicts are :mod:`lbcs_jax.claims` (``reproduced``, ``not reproduced``,
``contradicted``, ``unresolved``), whose names this module re-exports.
"""

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .claims import IMPLEMENTED_CLAIMS as IMPLEMENTED_CLAIMS
from .claims import NEAR_HORIZONTAL_RAD as NEAR_HORIZONTAL_RAD
from .claims import REACH_TIME_RTOL as REACH_TIME_RTOL
from .claims import RUN_CLAIMS as RUN_CLAIMS
from .claims import Run as Run
from .claims import certificate_claims as certificate_claims
from .claims import claim_constraints_respected as claim_constraints_respected
from .claims import claim_hovering as claim_hovering
from .claims import claim_inputs_bounded as claim_inputs_bounded
from .claims import claim_lyapunov_nonincreasing as claim_lyapunov_nonincreasing
from .claims import claim_near_horizontal as claim_near_horizontal
from .claims import claim_physical_realizability as claim_physical_realizability
from .claims import claim_reach_time as claim_reach_time
from .claims import claim_reaches_target as claim_reaches_target
from .claims import evaluate_claims as evaluate_claims
from .claims import evaluate_claims_unchecked as evaluate_claims_unchecked
from .formulation import FORMULATIONS
from .mirror import mirror_check
from .model import inputs_for_accelerations
from .params import Scenario, scenario
from .robustness_claim import PAPER_REACH_TIME as PAPER_REACH_TIME  # re-exported: the claims' reach times
from .robustness_claim import ROBUSTNESS_CONDITIONS, RobustnessConditions
from .simulate import (
    SIMULATE_SETTINGS,
    Settings,
    Trajectory,
    axis_parted_at,
    simulate,
    verification_partner,
    verify_jit,
)
from .store import atomic_savez, atomic_write_text, provenance, write_json

REPRODUCE_SETTINGS = SIMULATE_SETTINGS
"""Settings of ``lbcs reproduce``: one run's defaults, :data:`~lbcs_jax.simulate.SIMULATE_SETTINGS`.
Scenario 2 approaches along y (a lateral passage, across a relay): the mirror model declines it and the
full integration gets through under this step cap (docs/numerics.md, section 5)."""

PAPER_SNAPSHOTS = {1: (0.0, 10.0, 36.0, 300.0), 2: (0.0, 10.0, 45.0, 250.0)}
"""Snapshot times of the paper's Figs. 5 and 12."""
ANGLE_SETS = {
    "default": (np.pi / 4, np.pi / 4, np.pi / 2),
    "tight": (0.1, 0.1, 0.3),
    "loose": (1.4, 1.4, 3.0),
}
"""(φmax, θmax, ψmax) choices over which the verdicts are repeated (rad)."""


_axis_parted = jax.jit(axis_parted_at, static_argnames=("sa", "sb"))


def _one_minus_abs_tanh(eta):
    m = np.exp(-2.0 * np.abs(eta))
    return 2 * m / (1 + m)


def _verified(sc: Scenario, settings: Settings, traj: Trajectory):
    """``traj`` checked by its verification partner: (labelled trajectory, the partner's summary,
    the per-axis confirmed spans (3,), s)."""
    sb = verification_partner(settings)
    t = time.perf_counter()
    other = simulate(sc.x0, sc.params, sc.t1, settings=sb)
    jax.block_until_ready(other)
    partner = {
        "solver": sb.solver,
        "rtol": sb.rtol,
        "atol": sb.atol,
        "outcome": other.label,
        "t_end": float(other.t_end),
        "num_steps": int(other.num_steps),
        "wall_s": time.perf_counter() - t,
        "verify_atol": settings.verify_atol,
        "verify_rtol": settings.verify_rtol,
    }
    axis_until = np.asarray(_axis_parted(traj, other, sc.params, sa=settings, sb=sb))
    return verify_jit(traj, other, sc.params, sa=settings, sb=sb), partner, axis_until


def run_scenario(
    n: int, *, t1: float = 300.0, settings: Settings = REPRODUCE_SETTINGS, angle_max=None, verify: bool = False
) -> Run:
    """Simulate scenario ``n`` and derive what the claims need.

    With ``verify`` a second integration (:func:`~lbcs_jax.simulate.verification_partner`: the crossing
    solver at 10× tighter tolerances) checks the run: where the two part, the label becomes
    ``unresolved`` with ``parted_at`` (:func:`~lbcs_jax.simulate.verify_trajectories`), and
    ``axis_trusted_until`` says how long each position axis alone stays confirmed
    (:func:`~lbcs_jax.simulate.axis_parted_at`)."""
    kw = {} if angle_max is None else {"angle_max": tuple(angle_max)}
    sc = scenario(n, t1=t1, **kw)
    t = time.perf_counter()
    traj = simulate(sc.x0, sc.params, sc.t1, settings=settings)
    jax.block_until_ready(traj)
    wall = time.perf_counter() - t
    partner = axis_until = None
    if verify:
        traj, partner, axis_until = _verified(sc, settings, traj)
    v = np.asarray(traj.valid)
    form = FORMULATIONS[settings.formulation]
    ys = jnp.asarray(np.asarray(traj.ys)[v])
    xs = np.asarray(traj.xs)[v]
    e = np.asarray(jax.vmap(form.position_error, (0, None))(ys, sc.params))
    if settings.formulation == "barrier":
        vel_margin = _one_minus_abs_tanh(np.asarray(ys)[:, 6:12])
    else:
        vel_margin = 1 - np.abs(xs[:, 6:12]) / np.asarray(sc.params.limits.vel_max)
    acc = jax.vmap(form.accelerations, (0, None))(ys, sc.params)
    U, ok = jax.vmap(inputs_for_accelerations, (0, 0, None))(jnp.asarray(xs), acc, sc.params)
    return Run(
        scenario=sc,
        traj=traj,
        wall_s=wall,
        ts=np.asarray(traj.ts)[v],
        xs=xs,
        dist=np.linalg.norm(e, axis=1),
        vel_margin=vel_margin,
        acc=np.asarray(acc),
        U=np.asarray(U),
        U_ok=np.asarray(ok),
        partner=partner,
        axis_trusted_until=axis_until,
    )


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _partner_sentence(run: Run) -> str:
    """One line on the verification partner and where it parts from the run."""
    p, tr = run.partner, run.traj
    head = f"verified by {p['solver']} at rtol {p['rtol']:g}, atol {p['atol']:g}: {p['outcome']}, "
    head += f"{p['num_steps']} steps, {p['wall_s']:.1f} s wall; "
    if not np.isfinite(float(tr.parted_at)):
        if np.isfinite(float(tr.modelled_from)):
            return head + (
                f"the two agree on the position up to the mirror model (from t = {float(tr.modelled_from):.6g} s; "
                "positions are not compared after it, the labels are)"
            )
        return head + "the two agree on the position over the whole run"
    axes = ", ".join(f"{a} {v:.6g} s" for a, v in zip("xyz", run.axis_trusted_until, strict=True))
    return head + f"they part at t = {float(tr.parted_at):.6g} s (per axis: {axes}); the claims use the part before"


def lateral_mirror(run: Run, *, formulation: str = "barrier") -> list[dict]:
    """The mirror law (:func:`lbcs_jax.mirror.mirror_check`) at each target crossing of ``run``: the
    lateral energy after / before at equal G, per axis, per crossing (JSON-ready)."""
    rows = []
    ts, modelled = np.asarray(run.traj.ts), np.asarray(run.traj.modelled)
    for c in mirror_check(run.traj, run.scenario.params, formulation=formulation):
        row = {"t_cross_s": c.t_cross, "applicable": c.applicable, "kept": c.kept, "reason": c.reason}
        # the mirror model's own crossing: its energies hold by construction, so this is no check
        row["modelled"] = bool(np.any(modelled & (np.abs(ts - c.t_cross) <= _MODELLED_WINDOW_S)))
        row["n_samples"] = int(c.g.size)
        # the samples after a crossing (≤ 1 m out) are past a verification partner's parting there
        row["after_parting"] = bool(c.t_cross + 1.0 > float(run.traj.parted_at))
        if c.applicable:
            for k, axis in enumerate("xy"):
                row[f"ratio_{axis}"] = [float(np.min(c.ratio[:, k])), float(np.max(c.ratio[:, k]))]
        rows.append(row)
    return rows


_MODELLED_WINDOW_S = 0.5  # a crossing is the model's where a saved time this close to it is inside a ball


def _mirror_sentence(row: dict) -> str:
    head = f"crossing at {row['t_cross_s']:.5g} s: "
    if row.get("after_parting"):
        head += "(its after-side is past where the verification partner parts from the run: not a result) "
    if row.get("modelled"):
        return head + (
            "the lateral motion through it is the mirror model's (the energy at equal G by construction, the "
            "phase modelled), so this is not a check of the law"
        )
    if not row["applicable"]:
        return head + f"the mirror law does not apply or cannot be checked ({row['reason']})"
    spans = ", ".join(f"{a} {row[f'ratio_{a}'][0]:.3g}–{row[f'ratio_{a}'][1]:.3g}" for a in "xy")
    if row["kept"]:
        return (
            head + f"lateral energy after/before {spans}: the mirror law is kept (the energy; the phase is not checked)"
        )
    return head + (
        f"lateral energy after/before {spans}: the mirror law is broken, so the lateral state after it is "
        "not a result of this run"
    )


def _claims_markdown(claims: dict, sensitivity: dict, mirror: dict | None = None) -> str:
    lines = ["# Claims of Raj et al. (2020) against lbcs_jax measurements", ""]
    for n, rows in claims.items():
        lines += [f"## Scenario {n}", "", "| claim | where | verdict | evidence |", "|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['claim']} | {r['where']} | **{r['verdict']}** | {r['evidence']} |")
        lines.append("")
        if mirror and mirror.get(n):
            lines += ["Lateral motion through the crossings (the mirror law, docs/numerics.md section 2):", ""]
            lines += [f"- {_mirror_sentence(row)}" for row in mirror[n]] + [""]
    if sensitivity:
        names = list(sensitivity)
        lines += ["## Verdicts over the angle limits (φmax, θmax, ψmax), which the paper does not give", ""]
        head = " | ".join(f"{k} {tuple(round(a, 3) for a in ANGLE_SETS[k])}" for k in names)
        lines += [f"| scenario | claim | {head} |", "|---|---|" + "---|" * len(names)]
        for n in (1, 2):
            keys = [r["key"] for r in sensitivity[names[0]][n]]
            for i, key in enumerate(keys):
                cells = " | ".join(sensitivity[k][n][i]["verdict"] for k in names)
                lines.append(f"| {n} | {key} | {cells} |")
        lines.append("")
    return "\n".join(lines)


def _implemented_rows(n: int, conditions: RobustnessConditions | None, log) -> list:
    """The rows of :data:`IMPLEMENTED_CLAIMS` for scenario ``n`` (none without ``conditions``)."""
    if conditions is None:
        return []
    rows = [claim(n, conditions) for claim in IMPLEMENTED_CLAIMS]
    for r in rows:
        log(f"  {r['key']}: {r['verdict']} ({r['measured'].get('wall_s', 0.0):.1f} s wall)", flush=True)
    return rows


def _log_run(run: Run, log) -> None:
    """Log a run's label, end, steps and wall time, and its verification partner's line."""
    tr = run.traj
    log(
        f"  {tr.label}: t_end = {float(tr.t_end):.7g} s, {int(tr.num_steps)} steps, {run.wall_s:.1f} s wall "
        f"(incl. compilation on the first run)",
        flush=True,
    )
    if run.partner is not None:
        log(f"  {_partner_sentence(run)}", flush=True)


def _main_run(n: int, run: Run, out: Path, settings: Settings, log) -> dict:
    """The main run (first angle set) of scenario ``n``: its mirror-law check at each crossing and its
    mirror model logged, its files written (:func:`_write_scenario_files`); return its ``runs`` entry
    of claims.json."""
    tr = run.traj
    mirror = lateral_mirror(run, formulation=settings.formulation)
    for row in mirror:
        log(f"  {_mirror_sentence(row)}", flush=True)
    if int(tr.n_modelled):
        log(
            f"  lateral motion modelled (mirror model) in {int(tr.n_modelled)} ball(s) from "
            f"t = {float(tr.modelled_from):.6g} s",
            flush=True,
        )
    meta = {
        "outcome": tr.label,
        "n_modelled": int(tr.n_modelled),
        "modelled_from": None if np.isnan(float(tr.modelled_from)) else float(tr.modelled_from),
        "t_end": float(tr.t_end),
        "num_steps": int(tr.num_steps),
        "wall_s": run.wall_s,
        "final_distance_m": float(tr.final_distance),
        "lateral_mirror": mirror,
        "parted_at": _finite_or_none(tr.parted_at),
        "L_parted_at": _finite_or_none(tr.L_parted_at),
        "axis_trusted_until": None
        if run.axis_trusted_until is None
        else [_finite_or_none(v) for v in run.axis_trusted_until],
        "partner": run.partner,
    }
    _write_scenario_files(n, run, out)
    return meta


def _write_scenario_files(n: int, run: Run, out: Path) -> None:
    """Write the main run of scenario ``n`` into ``out``: ``scenario{n}.npz`` (the trajectory, its labels and
    where it parts from its partner) and the path, states and inputs figures."""
    from .plotting import plot_controls, plot_path, plot_states

    tr = run.traj
    atomic_savez(
        out / f"scenario{n}.npz",
        ts=np.asarray(tr.ts),
        xs=np.asarray(tr.xs),
        L=np.asarray(tr.L),
        outcome=np.asarray(tr.label),
        valid=np.asarray(tr.valid),
        ys_internal=np.asarray(tr.ys),
        modelled=np.asarray(tr.modelled),
        parted_at=np.asarray(tr.parted_at),
        axis_trusted_until=np.full(3, np.nan) if run.axis_trusted_until is None else run.axis_trusted_until,
    )
    title = f"Scenario {n} ({tr.label} at t = {float(tr.t_end):.6g} s)"
    if np.isfinite(float(tr.parted_at)):
        title = f"Scenario {n} (unresolved from t = {float(tr.parted_at):.6g} s: two integrations part)"
    plot_path(run, PAPER_SNAPSHOTS[n], title=title).savefig(out / f"scenario{n}_path.png", dpi=110)
    plot_states(run, title=title).savefig(out / f"scenario{n}_states.png", dpi=110)
    plot_controls(run, title=title).savefig(out / f"scenario{n}_inputs.png", dpi=110)


def reproduce(
    out_dir,
    *,
    t1: float = 300.0,
    settings: Settings = REPRODUCE_SETTINGS,
    angle_sets=ANGLE_SETS,
    verify: bool = True,
    robustness: RobustnessConditions | None = ROBUSTNESS_CONDITIONS,
    log=print,
):
    """Run scenarios 1 and 2, write npz/figures/claims to ``out_dir``; return the claims dict.

    Args:
        out_dir: output folder (created).
        t1: horizon, s.
        settings: numerical settings (default :data:`REPRODUCE_SETTINGS`).
        angle_sets: mapping name → (φmax, θmax, ψmax); the first is the main run.
        verify: check every run by a second integration at 10× tighter tolerances (default; ≈ 2.5×
            the cost): where they part the run is ``unresolved`` and the claims are measured
            on the part before (:func:`evaluate_claims`).
        robustness: the conditions of the ``robust_as_flown`` row (:data:`IMPLEMENTED_CLAIMS`; default
            :data:`~lbcs_jax.robustness_claim.ROBUSTNESS_CONDITIONS`: 500 Hz, T/W 2, mass ±10 %, 2 m/s
            wind), flown over at most ``t1`` (a shorter reproduction flies a shorter horizon, where a
            run that neither violates nor reaches is ``unresolved``); ``None`` leaves the row out.
        log: progress printer (``None`` for silence).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda *a, **k: None)
    claims, sensitivity, runs_meta = {}, {}, {}
    flown = None if robustness is None else robustness._replace(t1=min(float(robustness.t1), t1))
    for k, (name, amax) in enumerate(angle_sets.items()):
        sensitivity[name] = {}
        for n in (1, 2):
            log(f"scenario {n}, angle limits {name} {tuple(round(a, 3) for a in amax)} ...", flush=True)
            run = run_scenario(n, t1=t1, settings=settings, angle_max=amax, verify=verify)
            rows = evaluate_claims(n, run)
            sensitivity[name][n] = rows
            _log_run(run, log)
            if k == 0:
                claims[n] = rows + _implemented_rows(n, flown, log)
                runs_meta[n] = _main_run(n, run, out, settings, log)
    if len(angle_sets) == 1:
        sensitivity = {}
    payload = {
        "settings": settings._asdict(),
        "t1": t1,
        "runs": runs_meta,
        "claims": {str(n): rows for n, rows in claims.items()},
        "angle_sets": {k: list(v) for k, v in angle_sets.items()},
        "robustness_conditions": None if flown is None else flown._asdict(),
        "sensitivity": {k: {str(n): rows for n, rows in v.items()} for k, v in sensitivity.items()},
        "provenance": provenance(),
    }
    write_json(out / "claims.json", payload)  # strict: non-finite numbers as null
    mirror = {n: meta["lateral_mirror"] for n, meta in runs_meta.items()}
    atomic_write_text(out / "claims.md", _claims_markdown(claims, sensitivity, mirror))
    log(f"wrote {out}/claims.md, claims.json, scenario{{1,2}}.npz and figures", flush=True)
    return payload
