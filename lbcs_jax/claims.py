"""The paper's claims as measured verdicts: one row per claim of a scenario run.

:func:`evaluate_claims` turns a :class:`Run` (a scenario's trajectory and the series derived from it,
as :func:`lbcs_jax.reproduce.run_scenario` builds it) into the rows of the claims table: one function
per claim measured on the run (:data:`RUN_CLAIMS`), the rows the certificates decide alone
(:func:`certificate_claims`), and a verified run's rows measured before its partner parts from it
(:func:`claims_before_parting`). The claims of the implemented loop are :data:`IMPLEMENTED_CLAIMS`.

Verdicts: ``reproduced`` (the measurement agrees with the claim), ``not reproduced`` (a
measured number differs from the paper's), ``contradicted`` (the measurement shows the
opposite of the claim), ``unresolved`` (the integration could not faithfully reach the
part of the trajectory the claim is about).
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .certify import certify, trap_level
from .params import CONTROL_NAMES, STATE_NAMES, Scenario
from .realizability import summarize_realizability
from .robustness_claim import PAPER_REACH_TIME, claim_robust_as_flown, reach_time_lower_bound
from .simulate import Settings, Trajectory

NEAR_HORIZONTAL_RAD = 0.05
"""Threshold for "near-horizontal": max(|φ|, |θ|) ≤ 0.05 rad (≈ 2.9°); the paper gives none."""
REACH_TIME_RTOL = 0.1
"""A reach time within 10 % of the paper's counts as reproduced."""


class Run(NamedTuple):
    """One scenario run: the preset, its trajectory, wall time (s) and derived series."""

    scenario: Scenario
    traj: Trajectory
    wall_s: float
    ts: np.ndarray  # (n,) reached saved times
    xs: np.ndarray  # (n, 12) natural states
    dist: np.ndarray  # (n,) |position − τ| from the internal state
    vel_margin: np.ndarray  # (n, 6) 1 − |vel|/vmax from the internal state (exact)
    acc: np.ndarray  # (n, 6) closed-loop accelerations, from the internal state
    U: np.ndarray  # (n, 6) virtual inputs, NaN where undefined
    U_ok: np.ndarray  # (n, 6) bool
    partner: dict | None = None  # with verification: the second integration (settings, label, steps, wall)
    axis_trusted_until: np.ndarray | None = None  # (3,) with verification: where the runs part per axis, s


def _claim(key, claim, where, measured, verdict, evidence):
    return {"key": key, "claim": claim, "where": where, "measured": measured, "verdict": verdict, "evidence": evidence}


_TRUSTED_LABELS = ("converged", "not_converged", "max_steps")


def evaluate_claims(n: int, run: Run) -> list:
    """One row per claim of the paper for scenario ``n``, each with a number and a verdict.

    A run whose verification partner parted from it (finite ``parted_at``; labelled ``unresolved``,
    or ``max_steps`` as the partner does not relabel that) is measured on the part before the parting
    only (:func:`claims_before_parting`)."""
    tr, sc = run.traj, run.scenario
    r_tau = float(sc.params.target.radius)
    parted = np.isfinite(float(tr.parted_at)) and run.axis_trusted_until is not None
    if parted and tr.label in (*_TRUSTED_LABELS, "unresolved"):
        return _with_confirmed_L(claims_before_parting(n, run, r_tau), n, run, r_tau) + certificate_claims(sc)
    t_end = float(tr.t_end)
    finished = tr.label in ("converged", "not_converged")
    span = f"over [0, {t_end:.6g}] s"
    if tr.label == "unresolved":
        span += " (labelled unresolved: a check of the run failed)"
    elif not finished:
        span += f" (the integration stopped there: {tr.label})"
    if int(tr.n_modelled):
        span += f" (the lateral motion inside the crossings from {float(tr.modelled_from):.5g} s: the mirror model)"
    rows = evaluate_claims_unchecked(n, run, finished, span, r_tau)
    if tr.label in _TRUSTED_LABELS:
        rows = _with_confirmed_L(rows, n, run, r_tau)
    else:
        # The integration itself is untrustworthy (L rose, left D(L), ...): no verdict stands.
        for row in rows:
            row["verdict"] = "unresolved"
            row["evidence"] = f"the run is labelled {tr.label}, so no measurement of it is trusted; " + row["evidence"]
    return rows + certificate_claims(sc)


def trusted_part(run: Run, t_parted: float) -> Run:
    """``run`` cut to its saved times before ``t_parted``, as if the integration had stopped at the last.

    Args:
        run: a :class:`Run` with at least one saved time before ``t_parted``.
        t_parted: where its verification partner parts from it, s.

    Returns:
        The :class:`Run` of the saved times t < ``t_parted`` (the trajectory's ``valid``, ``t_end`` and
        ``final_distance`` cut alike).
    """
    keep = run.ts < t_parted
    tr = run.traj
    last = int(np.sum(keep)) - 1
    cut = tr._replace(
        valid=jnp.asarray(np.asarray(tr.valid) & (np.asarray(tr.ts) < t_parted)),
        t_end=jnp.asarray(run.ts[last]),
        final_distance=jnp.asarray(run.dist[last]),
    )
    arrays = {k: getattr(run, k)[keep] for k in ("ts", "xs", "dist", "vel_margin", "acc", "U", "U_ok")}
    return run._replace(traj=cut, **arrays)


def _parting_note(t_p: float) -> str:
    return f"a second integration at 10× tighter tolerances parts from this one at t = {t_p:.6g} s"


def claims_before_parting(n: int, run: Run, r_tau: float) -> list:
    """The claim rows of a run whose verification partner parts from it at ``traj.parted_at``.

    Measured on the part before it (:func:`trusted_part`), as for a run that stopped there, except that
    ``hovering`` also reads each position axis up to where the two runs part on that axis alone
    (:func:`hovering_on_confirmed_axes`). With fewer than two saved times before the parting nothing is
    measured: every row is ``unresolved``.

    Args:
        n: scenario number; run: the verified :class:`Run`; r_tau: target radius, m.

    Returns:
        One row per claim of :data:`RUN_CLAIMS`.
    """
    t_p = float(run.traj.parted_at)
    note = _parting_note(t_p)
    if np.sum(run.ts < t_p) < 2:
        rows = evaluate_claims_unchecked(n, run, False, f"over [0, {float(run.ts[-1]):.6g}] s", r_tau)
        for row in rows:
            row["verdict"] = "unresolved"
            row["evidence"] = f"{note}, before its second saved time: nothing is confirmed; " + row["evidence"]
        return rows
    part = trusted_part(run, t_p)
    span = f"over [0, {float(part.ts[-1]):.6g}] s ({note}: nothing later is a result)"
    rows = evaluate_claims_unchecked(n, part, False, span, r_tau)
    return [hovering_on_confirmed_axes(row, run, part, r_tau) if row["key"] == "hovering" else row for row in rows]


def _with_confirmed_L(rows: list, n: int, run: Run, r_tau: float) -> list:
    """``rows`` with the ``lyapunov_nonincreasing`` row measured where a second integration confirms L.

    L is verified on its own (``traj.L_parted_at``, :func:`~lbcs_jax.simulate.verify_trajectories`): it
    is often confirmed long after the positions part, and never past a mirror model's take-over (L there
    rests on the model). The row reads L before ``L_parted_at``, or over the whole run where L is
    confirmed to its end (a parting of the positions notwithstanding); with fewer than two saved times
    before ``L_parted_at`` it is ``unresolved``. Unverified runs, and verified ones confirmed everywhere,
    keep their row.
    """
    t_L = float(run.traj.L_parted_at)
    if run.axis_trusted_until is None or not (np.isfinite(t_L) or np.isfinite(float(run.traj.parted_at))):
        return rows
    note = "L confirmed by a second integration at 10× tighter tolerances {}"
    key = "lyapunov_nonincreasing"
    if np.isnan(t_L) or np.sum(run.ts < t_L) >= 2:
        part = run if np.isnan(t_L) else trusted_part(run, t_L)
        where = "to the end" if np.isnan(t_L) else f"before t = {t_L:.6g} s, not from there"
        end = float(run.traj.t_end) if np.isnan(t_L) else float(part.ts[-1])
        span = f"over [0, {end:.6g}] s ({note.format(where)})"
        new = claim_lyapunov_nonincreasing(n, part, finished=False, span=span, r_tau=r_tau)
        new["measured"] = dict(new["measured"], L_confirmed_until=float(part.ts[-1]))
    else:
        row = next(r for r in rows if r["key"] == key)
        ev = f"{note.format(f'only before t = {t_L:.6g} s')}, before its second saved time: nothing is confirmed"
        new = dict(row, verdict="unresolved", evidence=ev)
    return [new if r["key"] == key else r for r in rows]


def hovering_on_confirmed_axes(row: dict, run: Run, part: Run, r_tau: float) -> dict:
    """The ``hovering`` row of a parted run, decided by one position axis where the whole position is not.

    |e| ≥ |e_k|: if after the arrival (which must lie in ``part``, before the parting) some axis k is
    farther than r_τ plus the verification tolerance from the target's at a saved time where the two
    integrations still agree on that axis (before ``run.axis_trusted_until[k]``), the vehicle has left
    r_τ: ``contradicted``. Otherwise the row of the part before the parting, its evidence worded for
    the parting.
    """
    t_p = float(run.traj.parted_at)
    t_reach = _entry_time(part, r_tau)
    if row["verdict"] != "unresolved":
        return row
    e = run.xs[:, 0:3] - np.asarray(run.scenario.params.target.tau)
    until = np.asarray(run.axis_trusted_until, float)
    tol = run.partner["verify_atol"] + run.partner["verify_rtol"] * np.abs(e)
    out = (run.ts[:, None] >= (np.inf if t_reach is None else t_reach)) & (run.ts[:, None] < until[None, :])
    out &= np.abs(e) > r_tau + tol
    if not np.any(out):
        where = "never enters r_τ" if t_reach is None else f"is inside r_τ from t = {t_reach} s"
        ev = f"until {_parting_note(t_p)} the vehicle {where}, and no position axis confirmed beyond that "
        ev += "shows it leaving r_τ after an arrival."
        return dict(row, evidence=ev)
    i, k = np.unravel_index(np.argmax(np.where(out, np.abs(e), -np.inf)), e.shape)
    axis = "xyz"[k]
    row = dict(row, verdict="contradicted")
    row["measured"] = dict(row["measured"], confirmed_axis=axis, confirmed_axis_offset_m=float(abs(e[i, k])))
    row["evidence"] = (
        f"the vehicle enters r_τ at t = {t_reach} s; the two integrations part on the whole position at "
        f"t = {t_p:.6g} s but agree on its {axis} coordinate until t = {until[k]:.6g} s, and that is "
        f"{abs(e[i, k]):.3g} m from the target's at t = {run.ts[i]:.6g} s: more than r_τ away after the arrival "
        f"(|e| ≥ |e_{axis}|)."
    )
    return row


def certificate_claims(sc: Scenario) -> list:
    """Claim rows decided by the certificates of :mod:`lbcs_jax.certify` alone (no integration)."""
    cert = certify(sc.x0, sc.params, t1=sc.t1)
    t1 = sc.t1
    settle, low, level = float(cert.settle_time_bound), float(cert.L_lower_t1), float(cert.settled_level)
    r_tau = float(sc.params.target.radius)
    rest = bool(cert.cannot_settle_by_t1)
    return [
        _claim(
            "at_rest_at_target",
            f"at rest at the target within the {t1:g} s shown (hovering from t ≈ t_τ)",
            "section VI, Figs. 5–6, 12–13",
            {
                "settle_time_bound_s": settle,
                "L_lower_bound_at_t1": low,
                "settled_set_L_bound": level,
                "L0": float(cert.L0),
                "rate_bound": float(cert.rate_bound),
                "barrier_sum_floor_in_target_at_t1": float(cert.target_barrier_floor_t1),
            },
            "contradicted" if rest else "unresolved",
            f"certificate (docs/certificates.md, no integration): L(t) ≥ L0 − R·t = {float(cert.L0):.7g} − "
            f"{float(cert.rate_bound):.6g}·t, so L({t1:g}) ≥ {low:.7g}, while L ≤ {level:.6g} on the settled set "
            f"(within r_τ = {r_tau:g} m, speeds ≤ 0.05 m/s, rates ≤ 0.05 rad/s, angles ≤ half their bounds): no "
            f"trajectory from x0 is at rest at the target before t = {settle:.6g} s. Inside the target sphere at "
            f"any t ≤ {t1:g} s the barrier sum is ≥ {float(cert.target_barrier_floor_t1):.4g}, so some velocity or "
            "angle is then close to its bound — the paper's Fig. 15 (velocities near their maximum while "
            "'hovering') is consistent with this. Theorem 2's limit t → ∞ is not contradicted.",
        )
    ]


# ---- the claims measured on a run: one function per claim -------------------------------------
#
# Every claim function takes ``(n, run, *, finished, span, r_tau)`` (see
# :func:`evaluate_claims_unchecked`) and returns one row of :func:`_claim`; it reads only the
# reached part of the run. :data:`RUN_CLAIMS` lists them in the order of the claims table.


def _trusted_L(tr: Trajectory) -> np.ndarray:
    """L at the reached saved times of ``tr``."""
    return np.asarray(tr.L)[np.asarray(tr.valid)]


def _entry_time(run: Run, r_tau: float) -> float | None:
    """First saved time with |position − τ| ≤ r_τ (the measured t_τ), or None if there is none."""
    inside = np.nonzero(run.dist <= r_tau)[0]
    return float(run.ts[inside[0]]) if len(inside) else None


def _leaves_after(run: Run, t_reach: float | None, r_tau: float) -> bool:
    """Whether the run is farther than r_τ from τ at a saved time from ``t_reach`` on."""
    return t_reach is not None and bool(np.any(run.dist[run.ts >= t_reach] > r_tau))


def claim_lyapunov_nonincreasing(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether L never rises along the run: the paper's L̇ ≤ 0 (eq. (29)).

    Measures the largest rise of the saved L above its running minimum, relative to min L.

    Verdicts:
        ``reproduced``: the rise is at most ``Settings().lyap_rtol`` and the run is not labelled
        ``lyapunov_increase``. ``contradicted``: otherwise.

    Returns:
        The ``lyapunov_nonincreasing`` row.
    """
    tr = run.traj
    L = _trusted_L(tr)
    rise = float(np.max(L - np.minimum.accumulate(L)) / np.min(L))
    ok_L = tr.label != "lyapunov_increase" and rise <= Settings().lyap_rtol
    return _claim(
        "lyapunov_nonincreasing",
        "L̇ ≤ 0 along the closed loop",
        "eq. (29)",
        {"max_relative_rise": rise, "L0": float(L[0]), "L_end": float(L[-1])},
        "reproduced" if ok_L else "contradicted",
        f"largest rise of L above its running minimum {span}: {rise:.2e} (relative); "
        f"L fell from {L[0]:.7g} to {L[-1]:.7g}.",
    )


def claim_reaches_target(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether the vehicle gets to the target: "smooth trajectories from a designated initial
    position to a designated target" (abstract, section VI).

    Measures the closest approach to τ and the first saved time within r_τ.

    Verdicts:
        ``reproduced``: some saved time lies within r_τ of τ. ``unresolved``: none does (Theorem
        2's convergence is as t → ∞, so a finite run that never arrives decides nothing).

    Returns:
        The ``reaches_target`` row.
    """
    t_reach = _entry_time(run, r_tau)
    dmin = float(np.min(run.dist))
    return _claim(
        "reaches_target",
        "a smooth trajectory from the initial position to the target",
        "abstract, section VI",
        {"min_distance_m": dmin, "t_first_inside_s": t_reach},
        "reproduced" if t_reach is not None else "unresolved",
        f"closest approach {dmin:.3g} m {span}; inside r_τ = {r_tau:g} m from t = {t_reach} s.",
    )


def claim_reach_time(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether the vehicle arrives when the paper says: t_τ = 90 s in scenario 1 (Fig. 5 caption),
    t_τ = 70 s in scenario 2 (Fig. 12 caption, section VI-B) (:data:`PAPER_REACH_TIME`).

    Measures the first saved time within r_τ (our choice of r_τ; the paper gives none) and the
    earliest arrival the velocity bounds allow (:func:`~lbcs_jax.robustness_claim.reach_time_lower_bound`).

    Verdicts:
        ``contradicted``: the paper's t_τ is earlier than the velocity bounds allow, whatever the
        run. ``reproduced``: the run arrives within ±:data:`REACH_TIME_RTOL` of the paper's t_τ.
        ``not reproduced``: it arrives outside that window, or never arrives over a reached part
        that runs past the window's end. ``unresolved``: it never arrives and the reached part
        ends before the window does.

    Returns:
        The ``reach_time`` row.
    """
    tr, sc = run.traj, run.scenario
    paper_t = PAPER_REACH_TIME[n]
    t_reach = _entry_time(run, r_tau)
    t_min = reach_time_lower_bound(sc, r_tau)
    if paper_t < t_min:
        v_reach = "contradicted"
    elif t_reach is None:
        # Never within r_τ over the trusted part: decided once that part runs past the ±10 % window.
        v_reach = "not reproduced" if float(run.ts[-1]) > (1 + REACH_TIME_RTOL) * paper_t else "unresolved"
    else:
        v_reach = "reproduced" if abs(t_reach - paper_t) <= REACH_TIME_RTOL * paper_t else "not reproduced"
    return _claim(
        "reach_time",
        f"reach time t_τ ≈ {paper_t:g} s",
        "Fig. 5 caption" if n == 1 else "section VI-B",
        {"t_reach_s": t_reach, "paper_s": paper_t, "t_min_allowed_by_bounds_s": t_min},
        v_reach,
        f"first saved time within r_τ = {r_tau:g} m (our choice of r_τ): {t_reach} s (grid "
        f"{sc.t1 / (len(tr.ts) - 1):.3g} s); the paper says {paper_t:g} s; within ±{REACH_TIME_RTOL:.0%} counts as "
        f"reproduced. The velocity bounds alone forbid arrival before {t_min:.4g} s.",
    )


def _hovering_finished(run: Run, t_reach: float | None, r_tau: float) -> tuple[str, str]:
    """Hovering verdict and evidence of a run integrated up to t1."""
    t1 = run.scenario.t1
    if t_reach is None:
        return "unresolved", f"the horizon t1 = {t1:g} s ends before the vehicle reaches the target."
    after = run.ts >= t_reach
    ev = f"after t = {t_reach} s the distance stays ≤ {np.max(run.dist[after]):.3g} m up to t1 = {t1:g} s."
    return ("contradicted" if _leaves_after(run, t_reach, r_tau) else "reproduced"), ev


def _hovering_stopped(run: Run, t_reach: float | None, r_tau: float) -> tuple[str, str]:
    """Hovering verdict and evidence of a run whose integration stopped before t1 (``max_steps``).

    The reached part decides it when it already leaves r_τ after the arrival (``contradicted``), or
    when it stays inside since the arrival and the last saved L is at or below the trap level
    (:func:`~lbcs_jax.certify.trap_level`), which keeps the vehicle inside for good (``reproduced``).
    """
    tr, sc = run.traj, run.scenario
    ev = (
        f"no faithful integration past t = {float(tr.t_end):.7g} s ({tr.label} after {int(tr.num_steps)} steps, "
        f"{float(tr.final_distance):.2e} m from the target centre): at the arrival the barrier term γ3·G/D3 "
        "makes the lateral restoring gain diverge and x, y oscillate ever faster (docs/paper-notes.md)."
    )
    s = Settings()
    L_last, trap = float(_trusted_L(tr)[-1]), float(trap_level(sc.params.target.radius, sc.params))
    slack = s.lyap_atol + s.lyap_rtol * abs(L_last)  # the saved L is as accurate as the integration
    if _leaves_after(run, t_reach, r_tau):  # the trusted part already shows it leaving the sphere after the arrival
        return "contradicted", ev + f" The trusted part shows it leaving r_τ after the arrival at t = {t_reach} s."
    if t_reach is not None and L_last + slack <= trap:
        # inside since the arrival, and the trap keeps it inside from here on
        return "reproduced", ev + (
            f" Inside r_τ since t = {t_reach} s, and the trap certificate holds at the last saved time "
            f"(L = {L_last:.7g} ≤ {trap:.6g}): the vehicle stays within r_τ for good."
        )
    return "unresolved", ev + (
        f" Nor can the trap certificate settle it: L = {L_last:.7g} at the last saved time is above "
        f"the {trap:.6g} at or below which L would keep the vehicle within r_τ for good."
    )


def claim_hovering(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether the vehicle stays about the target after it arrives: "the quadrotor hovers over the
    target for t > t_τ" (section VI-A; Figs. 5–6, 12–13).

    Hovering is taken as staying within r_τ of τ at every saved time from the first entry on.

    Verdicts:
        ``reproduced``: the run stays within r_τ from its entry up to t1, or (integration stopped
        early) up to where it stopped, with the trap certificate keeping it inside from there on.
        ``contradicted``: it is farther than r_τ at a saved time after its entry. ``unresolved``:
        it never enters r_τ, or the integration stopped early and the trap certificate does not
        hold at the last saved time.

    Returns:
        The ``hovering`` row.
    """
    tr = run.traj
    t_reach = _entry_time(run, r_tau)
    v_hover, ev = (_hovering_finished if finished else _hovering_stopped)(run, t_reach, r_tau)
    return _claim(
        "hovering",
        "hovers about the target after arrival",
        "section VI-A, Figs. 5–6, 12–13",
        {"t_end_s": float(tr.t_end), "final_distance_m": float(tr.final_distance)},
        v_hover,
        ev,
    )


def claim_near_horizontal(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether roll and pitch stay small: "continuously minimise the roll and pitch of the quadrotor
    en route" and "near-to-horizontal orientation" (abstract, section VI).

    Measures max(|φ|, |θ|) over the reached saved times, the initial attitude included; yaw does
    not count.

    Verdicts:
        ``reproduced``: at most :data:`NEAR_HORIZONTAL_RAD` (our threshold; the paper gives none).
        ``contradicted``: above it.

    Returns:
        The ``near_horizontal`` row.
    """
    tilt = float(np.max(np.abs(run.xs[:, 3:5])))
    return _claim(
        "near_horizontal",
        "near-horizontal attitude en route",
        "abstract, section VI",
        {"max_abs_roll_pitch_rad": tilt, "threshold_rad": NEAR_HORIZONTAL_RAD},
        "reproduced" if tilt <= NEAR_HORIZONTAL_RAD else "contradicted",
        f"max(|φ|, |θ|) = {tilt:.3g} rad {span} (threshold {NEAR_HORIZONTAL_RAD} rad).",
    )


def claim_constraints_respected(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether the angle and velocity bounds hold: the constraints of section III-B stay satisfied,
    the solution stays in D(L) (Theorem 2).

    Measures the smallest relative margins min(1 − |angle|/amax) over φ, θ, ψ and
    min(1 − |vel|/vmax) over the six velocities (from the internal state, :class:`Run`).

    Verdicts:
        ``reproduced``: every margin is positive at every reached saved time and the run is not
        labelled ``left_domain``. ``contradicted``: otherwise.

    Returns:
        The ``constraints_respected`` row.
    """
    tr, sc = run.traj, run.scenario
    amax = np.asarray(sc.params.limits.angle_max)
    ang_margin = float(np.min(1 - np.abs(run.xs[:, 3:6]) / amax))
    vel_margin = float(np.min(run.vel_margin))
    worst = STATE_NAMES[6 + int(np.argmin(np.min(run.vel_margin, axis=0)))]
    ok_c = tr.label != "left_domain" and ang_margin > 0 and vel_margin > 0
    return _claim(
        "constraints_respected",
        "angle and velocity constraints respected",
        "section III-B, Theorem 2",
        {"min_rel_angle_margin": ang_margin, "min_rel_velocity_margin": vel_margin, "worst_velocity": worst},
        "reproduced" if ok_c else "contradicted",
        f"min 1 − |angle|/amax = {ang_margin:.3g}, min 1 − |vel|/vmax = {vel_margin:.3g} ({worst}) {span}"
        + (": respected, but the velocity rides its bound." if vel_margin < 1e-6 else "."),
    )


def claim_inputs_bounded(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether the virtual inputs of eq. (30) are defined and bounded: "continuous nonlinear control
    laws" (abstract; eq. (30), Figs. 10–11, 17–18).

    Counts the saved (time, input) pairs where U1x or U1y is undefined (zero direction factor) and
    takes max |U| of each input where defined.

    Verdicts:
        ``contradicted``: U1x or U1y is undefined somewhere, or max |U1x|, |U1y| or |U1z| exceeds
        1e3 N. ``reproduced``: otherwise.

    Returns:
        The ``inputs_bounded`` row.
    """
    sc = run.scenario
    undefined = int(np.sum(~run.U_ok[:, :2]))
    finite_U = np.where(run.U_ok, np.abs(run.U), 0.0)
    umax_by = np.max(finite_U, axis=0)
    return _claim(
        "inputs_bounded",
        "bounded, continuous control inputs",
        "eq. (30), Figs. 10–11, 17–18",
        {
            "saved_times_with_U1x_or_U1y_undefined": undefined,
            "max_abs_U": {k: float(v) for k, v in zip(CONTROL_NAMES, umax_by, strict=True)},
        },
        "contradicted" if undefined > 0 or np.max(umax_by[:3]) > 1e3 else "reproduced",
        (
            f"U1x/U1y undefined (zero direction factor) at {undefined} saved (time, input) pairs"
            f"{', including t = 0' if not np.all(run.U_ok[0, :2]) else ''}; "
            if undefined
            else "U1x, U1y defined at every saved time; "
        )
        + f"max |U1x|, |U1y|, |U1z| where defined: {umax_by[0]:.3g}, {umax_by[1]:.3g}, {umax_by[2]:.3g} N "
        f"(the vehicle weighs {float(sc.params.physical.m * sc.params.physical.g):.3g} N).",
    )


def claim_physical_realizability(n: int, run: Run, *, finished: bool, span: str, r_tau: float) -> dict:
    """Whether the decoupled inputs U1x, U1y, U1z can be one rotor thrust U1 along the body z-axis,
    as the model's eq. (4) has it (section II, eqs. (4)–(6); docs/studies/realizability.md).

    Measures, with :func:`~lbcs_jax.realizability.summarize_realizability`, the median fraction of
    the commanded horizontal force that one thrust along the actual body z-axis delivers, and the
    fraction of saved times at which the commanded force exceeds thrust_max.

    Verdicts:
        ``contradicted``: the median delivered fraction is below 0.5, or the force exceeds
        thrust_max at more than half the saved times. ``reproduced``: otherwise (also when no saved
        state has a horizontal command).

    Returns:
        The ``physical_realizability`` row.
    """
    rz = summarize_realizability(run.xs, run.acc, run.U, run.scenario.params)
    lat = rz["median_lateral_delivered"]
    bad = (lat is not None and lat < 0.5) or rz["fraction_over_thrust"] > 0.5
    return _claim(
        "physical_realizability",
        "the decoupled inputs U1x, U1y, U1z stand for one rotor thrust U1 (eq. 4)",
        "section II, eqs. (4)–(6)",
        rz,
        "contradicted" if bad else "reproduced",
        "one thrust along the actual body z-axis would deliver a median "
        + ("n/a" if lat is None else f"{lat:.2%}")
        + f" of the commanded horizontal force ({rz['n_states_with_lateral_command']} saved states with one); "
        f"the paper's commands need a tilt of {rz['median_required_tilt_rad']:.3g} rad (median) while the "
        f"attitude stays ≤ {rz['max_actual_tilt_rad']:.2g} rad; the force exceeds thrust_max = "
        f"{rz['thrust_max_N']:.3g} N at {rz['fraction_over_thrust']:.1%} of the saved times "
        "(docs/studies/realizability.md).",
    )


RUN_CLAIMS = (
    claim_lyapunov_nonincreasing,
    claim_reaches_target,
    claim_reach_time,
    claim_hovering,
    claim_near_horizontal,
    claim_constraints_respected,
    claim_inputs_bounded,
    claim_physical_realizability,
)
"""The claims measured on a run, in the order of the claims table; each is called as
``claim(n, run, finished=..., span=..., r_tau=...)`` and returns one row."""


IMPLEMENTED_CLAIMS = (claim_robust_as_flown,)
"""The claims measured on runs of the implemented loop (:mod:`lbcs_jax.robustness_claim`), last in the
claims table, after the certificate rows; each is called as ``claim(n, conditions)`` and returns one row.
They are evaluated for the main angle set only (not in the angle-limit sensitivity table)."""


def evaluate_claims_unchecked(n, run, finished, span, r_tau):
    """The claim rows from the reached (or confirmed) part of a run whose label is max_steps or better.

    Args:
        n: scenario number (1 or 2; picks the paper's reach time).
        run: the :class:`Run`.
        finished: whether the integration reached t1 (label ``converged`` or ``not_converged``).
        span: text naming the time span measured, for the evidence.
        r_tau: target radius r_τ, m.

    Returns:
        One row per claim of :data:`RUN_CLAIMS`, in that order.
    """
    return [claim(n, run, finished=finished, span=span, r_tau=r_tau) for claim in RUN_CLAIMS]
