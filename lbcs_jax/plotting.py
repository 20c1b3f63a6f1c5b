"""Matplotlib figures of trajectories (headless-safe: uses the Agg backend via Figure)."""

import numpy as np
from matplotlib.figure import Figure

from .model import rotation_matrix
from .outcomes import OUTCOMES
from .params import Params
from .questions import question_answers


def plot_trajectory(traj, params: Params, *, title: str = "") -> Figure:
    """Overview figure: 3-D path, position error, attitude, velocities and L(t).

    Args:
        traj: an unbatched :class:`~lbcs_jax.Trajectory`.
        params: the parameters it was simulated with (for the target and bounds).
        title: figure title; the outcome label is appended.

    Returns:
        A matplotlib ``Figure`` (save it with ``fig.savefig(path)``). Only saved points that are
        valid and finite are drawn; with fewer than two of them the figure says so instead.
    """
    ts, xs = np.asarray(traj.ts), np.asarray(traj.xs)
    v = np.asarray(traj.valid, bool) & np.isfinite(ts) & np.all(np.isfinite(xs), axis=-1)
    heading = f"{title}  outcome: {traj.label}".strip()
    if int(v.sum()) < 2:
        return _too_few_points_figure(heading, ts[v])
    ts, xs = ts[v], xs[v]
    L = np.asarray(traj.L)[v]
    tau = np.asarray(params.target.tau)
    vmax = np.asarray(params.limits.vel_max)
    fig = Figure(figsize=(13, 8), layout="constrained")
    fig.suptitle(heading)
    ax = fig.add_subplot(2, 3, 1, projection="3d")
    ax.plot(xs[:, 0], xs[:, 1], xs[:, 2], color="c")
    ax.scatter(*tau, color="r", marker="*", s=80, label="target")
    ax.scatter(*xs[0, :3], color="k", marker="o", label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)

    ax = fig.add_subplot(2, 3, 2)
    for k, name in enumerate(("x", "y", "z")):
        ax.semilogy(ts, np.maximum(np.abs(xs[:, k] - tau[k]), 1e-15), label=f"|{name} − τ{k + 1}|")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (m, floored at 1e-15)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 3)
    for k, name in enumerate(("φ", "θ", "ψ")):
        ax.plot(ts, xs[:, 3 + k], label=name, color="rgb"[k])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("attitude (rad)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 4)
    for k, name in enumerate(("v", "w", "u")):
        ax.plot(ts, xs[:, 6 + k], label=name)
    ax.axhline(vmax[2], color="0.5", ls=":", lw=1)
    ax.axhline(-vmax[2], color="0.5", ls=":", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("translational velocity (m/s)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 5)
    for k, name in enumerate(("v", "w", "u")):
        ax.semilogy(ts, np.maximum(1 - np.abs(xs[:, 6 + k]) / vmax[k], 1e-17), label=f"1 − |{name}|/{name}max")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("relative margin to the velocity bound")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 6)
    ax.semilogy(ts, L)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("L (eq. 20)")
    return fig


def _too_few_points_figure(heading: str, ts) -> Figure:
    """What :func:`plot_trajectory` draws when fewer than two saved points are valid and finite."""
    fig = Figure(figsize=(8, 3), layout="constrained")
    fig.suptitle(heading)
    ax = fig.add_subplot()
    ax.set_axis_off()
    if len(ts) == 0:
        msg = "no saved point of this trajectory is valid: nothing to plot"
    else:
        msg = f"only one saved point is valid (t = {float(ts[0]):g} s): nothing to plot"
    ax.text(0.5, 0.5, msg + "\n(the outcome label says why)", ha="center", va="center", wrap=True)
    return fig


def _quad_arms(x, l, scale):
    R = np.asarray(rotation_matrix(np.asarray(x[3:6])))
    c = np.asarray(x[:3])
    return [(c - scale * l * R[:, k], c + scale * l * R[:, k]) for k in (0, 1)]


def plot_path(run, snapshots, *, title: str = "", arm_scale: float = 10.0) -> Figure:
    """3-D path with the quadrotor drawn at the paper's snapshot times (cf. Figs. 5, 12).

    The arms (half length l) are drawn ``arm_scale`` times longer so they are visible at the
    scale of the flight; snapshots after the end of the integration are listed as not reached.
    """
    sc = run.scenario
    xs, ts = run.xs, run.ts
    tau = np.asarray(sc.params.target.tau)
    l = float(sc.params.physical.l)
    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(xs[:, 0], xs[:, 1], xs[:, 2], color="c", lw=1.5, label="path")
    ax.scatter(*tau, color="r", marker="*", s=90, label="target τ")
    missing = []
    for t in snapshots:
        if t > ts[-1] + 1e-9:
            missing.append(t)
            continue
        i = int(np.argmin(np.abs(ts - t)))
        for k, (a, b) in enumerate(_quad_arms(xs[i], l, arm_scale)):
            ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color="krb"[k % 2], lw=2)
        ax.text(*xs[i, :3], f" t={t:g}", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    note = f"; snapshots not reached: {', '.join(f'{t:g}' for t in missing)} s" if missing else ""
    ax.set_title(f"{title}\narms drawn ×{arm_scale:g}{note}", fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    return fig


def _shade_unconfirmed(axes, run) -> None:
    """Grey the times after a verification partner parted from the run (``traj.parted_at``): not a result."""
    t_p = float(getattr(run.traj, "parted_at", np.nan))
    if np.isfinite(t_p) and len(run.ts) and t_p < run.ts[-1]:
        for ax in axes:
            ax.axvspan(t_p, run.ts[-1], color="0.88", zorder=0, label="not confirmed (runs part)")


def plot_states(run, *, title: str = "") -> Figure:
    """Displacements, distance, attitudes, velocities and their margins, rates (cf. Figs. 6–9, 13–16)."""
    sc = run.scenario
    ts, xs = run.ts, run.xs
    tau = np.asarray(sc.params.target.tau)
    fig = Figure(figsize=(14, 8), layout="constrained")
    fig.suptitle(title)
    axs = fig.subplots(2, 3)
    for k, n in enumerate("xyz"):
        axs[0, 0].plot(ts, xs[:, k], label=n)
        axs[0, 0].axhline(tau[k], color=f"C{k}", ls=":", lw=0.8)
    axs[0, 0].set(xlabel="t (s)", ylabel="position (m)", title="displacements (dotted: target)")
    axs[0, 1].semilogy(ts, np.maximum(run.dist, 1e-16))
    axs[0, 1].axhline(float(sc.params.target.radius), color="k", ls=":", lw=0.8, label="r_τ")
    axs[0, 1].set(xlabel="t (s)", ylabel="|position − τ| (m)", title="distance to the target (log)")
    for k, n in enumerate(("φ", "θ", "ψ")):
        axs[0, 2].plot(ts, xs[:, 3 + k], color="rgb"[k], label=n)
    axs[0, 2].set(xlabel="t (s)", ylabel="angle (rad)", title="attitude")
    for k, n in enumerate("vwu"):
        axs[1, 0].plot(ts, xs[:, 6 + k], label=n)
    axs[1, 0].set(xlabel="t (s)", ylabel="velocity (m/s)", title="translational velocities")
    for k, n in enumerate(("v", "w", "u", "q", "p", "r")):
        axs[1, 1].semilogy(ts, np.maximum(run.vel_margin[:, k], 1e-300), label=n)
    axs[1, 1].set(xlabel="t (s)", ylabel="1 − |vel|/vmax", title="margins to the velocity bounds (log)")
    for k, n in enumerate("qpr"):
        axs[1, 2].plot(ts, xs[:, 9 + k], label=n)
    axs[1, 2].set(xlabel="t (s)", ylabel="rate (rad/s)", title="rotational velocities")
    _shade_unconfirmed(axs.flat, run)
    for ax in axs.flat:
        ax.legend(fontsize=8)
    return fig


def plot_controls(run, *, title: str = "") -> Figure:
    """Virtual inputs of eq. (30) along the run (cf. Figs. 10–11, 17–18), log scale.

    Undefined values (zero direction factor, e.g. at the level start) are marked on the
    time axis instead of being drawn.
    """
    ts, U, ok = run.ts, run.U, run.U_ok
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    fig.suptitle(title)
    a, b = fig.subplots(1, 2)
    for k, n in enumerate(("U1x", "U1y", "U1z")):
        a.semilogy(ts[ok[:, k]], np.abs(U[ok[:, k], k]), label=f"|{n}|")
        bad = ~ok[:, k]
        if bad.any():
            a.plot(
                ts[bad],
                np.full(bad.sum(), a.get_ylim()[0] if a.lines else 1.0),
                "x",
                color=f"C{k}",
                ms=4,
                label=f"{n} undefined",
            )
    a.set(xlabel="t (s)", ylabel="|force| (N)", title="constituents of U1 (log)")
    for k, n in enumerate(("U2", "U3", "U4")):
        b.semilogy(ts, np.maximum(np.abs(U[:, 3 + k]), 1e-20), label=f"|{n}|")
    b.set(xlabel="t (s)", ylabel="|U2|, |U3| (N), |U4| (N m)", title="torque inputs (log, floored at 1e-20)")
    _shade_unconfirmed((a, b), run)
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    return fig


def plot_sweep_rows(res) -> Figure:
    """One figure of a :class:`~lbcs_jax.SweepResult`: the count of each label, the final distances
    (log scale) and the first entries into r_τ.

    Returns:
        A matplotlib ``Figure``."""
    o = np.asarray(res.outcome)
    fig = Figure(figsize=(12, 3.8), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    counts = np.bincount(o, minlength=len(OUTCOMES))
    a.barh(list(OUTCOMES), counts, color=[f"C{i}" for i in range(len(OUTCOMES))])
    a.set(xlabel="samples", title=f"labels of {o.size} samples")
    d = np.asarray(res.final_distance)
    d = d[np.isfinite(d)]
    if d.size:
        b.hist(np.log10(np.maximum(d, 1e-300)), bins=30)
    b.set(xlabel="log10 final distance to the target (m)", ylabel="samples", title="where the runs ended")
    rt = np.asarray(res.reach_time)
    c.hist(rt[np.isfinite(rt)], bins=30)
    c.set(xlabel="reach time (s)", title=f"first entry into r_τ ({int(np.isfinite(rt).sum())} of {rt.size})")
    return fig


def plot_sweep(res, values, coords, summary) -> dict:
    """Figures of a sweep: outcome map over the first two sampled coordinates, histograms of
    the velocity margins and reach times, and the ROA radius per ray if rays were run.

    Returns:
        dict name → Figure.
    """
    figs = {}
    o = np.asarray(res.outcome)
    vals = np.asarray(values)
    fig = Figure(figsize=(6.5, 5), layout="constrained")
    ax = fig.add_subplot()
    xv = vals[:, 0]
    yv = vals[:, 1] if vals.shape[1] > 1 else np.zeros_like(xv)
    for i, name in enumerate(OUTCOMES):
        sel = o == i
        if sel.any():
            ax.scatter(xv[sel], yv[sel], s=18, color=f"C{i}", label=f"{name} ({sel.sum()})")
    ax.set_xlabel(f"{coords[0]} (offset from target if a position)")
    ax.set_ylabel(coords[1] if len(coords) > 1 else "—")
    frac = summary.get("roa_fraction")
    txt = (
        "n/a (no resolved sample)"
        if frac is None
        else f"{frac:.3f} [{summary['ci_low']:.3f}, {summary['ci_high']:.3f}]"
    )
    ax.set_title(f"outcomes; attracted fraction of resolved: {txt}", fontsize=9)
    ax.legend(fontsize=8)
    figs["outcome_map"] = fig

    fig = Figure(figsize=(11, 4), layout="constrained")
    a, b = fig.subplots(1, 2)
    mins = np.min(np.asarray(res.min_D) / 0.5, axis=1)  # relative to the value at rest for vmax = 1
    a.hist(np.log10(np.maximum(mins, 1e-300)), bins=30)
    a.set(xlabel="log10 min_d D_d (smallest velocity margin over the run)", ylabel="samples", title="velocity margins")
    rt = np.asarray(res.reach_time)
    b.hist(rt[np.isfinite(rt)], bins=30)
    b.set(
        xlabel="reach time (s)", ylabel="samples", title=f"first entry into r_τ ({np.isfinite(rt).sum()} of {rt.size})"
    )
    figs["margins_reach"] = fig

    if "questions" in summary:
        figs["questions_map"] = _plot_questions(res, xv, yv, coords, summary["questions"])

    if "rays" in summary:
        r = summary["rays"]
        d = np.asarray(r["directions"])
        ang = np.arctan2(d[:, 1], d[:, 0])
        lo, hi = np.asarray(r["low"]), np.asarray(r["high"])
        fig = Figure(figsize=(5.5, 5), layout="constrained")
        ax = fig.add_subplot(projection="polar")
        ax.plot(np.append(ang, ang[0]), np.append(lo, lo[0]), "o-", label="attracted up to")
        fin = np.isfinite(hi)
        ax.plot(ang[fin], hi[fin], "x", label="not attracted at")
        ax.set_title("ROA radius per ray (bisection bracket)", fontsize=9)
        ax.legend(fontsize=8, loc="lower left")
        figs["roa_rays"] = fig
    return figs


def _plot_questions(res, xv, yv, coords, questions) -> Figure:
    """Per sample: the answers of :func:`~lbcs_jax.sweep.question_answers` on the sampled plane."""
    a = question_answers(res, questions["t1"])
    (ry, rn), (ty, _), (sy, sn) = a["reaches"], a["certified_trapped"], a["settled"]
    classes = [
        ("settled at t1", sy, "C2", "o"),
        ("certified trapped in r_τ", ty & ~sy, "C0", "o"),
        ("reached r_τ, not certified", ry & ~ty & ~sy, "C1", "o"),
        ("never reaches r_τ", rn & ~sy, "C3", "x"),
        ("unresolved: stalled before r_τ", ~ry & ~rn & ~ty & ~sy, "0.5", "x"),
    ]
    fig = Figure(figsize=(6.5, 5), layout="constrained")
    ax = fig.add_subplot()
    for name, sel, colour, marker in classes:
        if sel.any():
            ax.scatter(xv[sel], yv[sel], s=22, color=colour, marker=marker, label=f"{name} ({int(sel.sum())})")
    cs = questions["cannot_settle"]
    ax.set_title(
        f"what each sample answers by t1 = {questions['t1']:g} s; settled: {int(sy.sum())} yes, {int(sn.sum())} no "
        f"({cs['n_yes']} ruled out by the certificate)",
        fontsize=9,
    )
    ax.set_xlabel(f"{coords[0]} (offset from target if a position)")
    ax.set_ylabel(coords[1] if len(coords) > 1 else "—")
    ax.legend(fontsize=8)
    return fig


def plot_tuning(history: list) -> dict:
    """Figures of a tuning run (:func:`~lbcs_jax.tune` history rows).

    Returns:
        ``{"loss": Figure, "gains": Figure}``: training and held-out loss per step (with the
        masked-sample counts and the held-out median reach time), and each tuned gain per
        step on a log axis.
    """
    steps = np.array([r["step"] for r in history])
    tr = np.array([np.nan if r["train"]["loss"] is None else r["train"]["loss"] for r in history])
    va = np.array([np.nan if r["val"]["loss"] is None else r["val"]["loss"] for r in history])
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(steps, tr, "o-", label="training")
    ax.plot(steps, va, "s-", label="held-out")
    masked = [r["train"]["n_masked"] + r["val"]["n_masked"] for r in history]
    if any(masked):
        for s, m in zip(steps, masked, strict=True):
            if m:
                ax.annotate(f"{m} masked", (s, va[s - steps[0]]), fontsize=7)
    ax.set_xlabel("step")
    ax.set_ylabel("loss (masked mean)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(1, 2, 2)
    rt = [np.nan if r["val"]["reach_time_median"] is None else r["val"]["reach_time_median"] for r in history]
    ax.plot(steps, rt, "o-", color="C2")
    ax.set_xlabel("step")
    ax.set_ylabel("held-out median reach time (s)")
    loss_fig = fig

    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for group in history[0]["gains"]:
        vals = np.array([r["gains"][group] for r in history])
        for i in range(vals.shape[1]):
            ax.semilogy(steps, vals[:, i], label=f"{group}[{i}]")
    ax.set_xlabel("step")
    ax.set_ylabel("gain value")
    ax.legend(fontsize=7, ncol=2)
    return {"loss": loss_fig, "gains": fig}


def plot_before_after(runs, tau) -> Figure:
    """Distance to the target and tilt √(φ² + θ²) against time for a few starts, before and after
    tuning; the legend carries each outcome label.

    Args:
        runs: per start, ``(before, after)``: unbatched :class:`~lbcs_jax.Trajectory` s with the initial
            and the tuned gains (the caller simulates: plotting draws, it integrates nothing).
        tau: the target (3,), m, the distances are measured to.
    """
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax_d = fig.add_subplot(1, 2, 1)
    ax_t = fig.add_subplot(1, 2, 2)
    tau_b = np.asarray(tau)
    for i, pair in enumerate(runs):
        for tr, ls, name in zip(pair, (":", "-"), ("before", "after"), strict=True):
            v = np.asarray(tr.valid)
            ts, xs = np.asarray(tr.ts)[v], np.asarray(tr.xs)[v]
            d = np.linalg.norm(xs[:, :3] - tau_b, axis=1)
            lab = f"start {i} {name} ({tr.label})"
            ax_d.semilogy(ts, np.maximum(d, 1e-12), ls, color=f"C{i}", label=lab)
            ax_t.plot(ts, np.hypot(xs[:, 3], xs[:, 4]), ls, color=f"C{i}", label=lab)
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("distance to target (m)")
    ax_t.set_xlabel("t (s)")
    ax_t.set_ylabel("tilt √(φ² + θ²) (rad)")
    ax_d.legend(fontsize=6)
    fig.suptitle("dotted: initial gains, solid: tuned gains")
    return fig


def plot_robustness_curves(curves: dict, *, title: str = "") -> Figure:
    """Violation and reach fractions with their Wilson intervals (error bars) against control rate and
    against thrust-to-weight, one line per gain set (studies/robustness.py).

    Args:
        curves: ``{gain set: {"control_rate_hz" | "thrust_to_weight": {"x": [...], "violation": [...],
            "reach": [...]}}}``, each fraction entry a dict with ``fraction``, ``ci_low``, ``ci_high``
            (:func:`lbcs_jax.implemented_sweep.implemented_summary`'s ``violation.overall`` and ``reach``).
    """
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharey=True)
    axis_names = (("control_rate_hz", "control rate (Hz)"), ("thrust_to_weight", "thrust-to-weight"))
    for col, (key, xlabel) in enumerate(axis_names):
        for row, what in enumerate(("violation", "reach")):
            ax = axes[row, col]
            for name, c in curves.items():
                if key not in c:
                    continue
                x = np.asarray(c[key]["x"], float)
                f = np.array([np.nan if a["fraction"] is None else a["fraction"] for a in c[key][what]])
                lo = np.array([a["ci_low"] for a in c[key][what]])
                hi = np.array([a["ci_high"] for a in c[key][what]])
                ax.errorbar(
                    x, f, yerr=[np.nan_to_num(f - lo), np.nan_to_num(hi - f)], marker="o", capsize=3, label=name
                )
            ax.set_xscale("log")
            ax.set_ylim(-0.05, 1.05)
            ax.set_xlabel(xlabel)
            ax.set_ylabel("violated fraction" if what == "violation" else "reached r_tau safely")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
