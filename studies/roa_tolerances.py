"""Which tolerances do a sweep config's verified answers need? (docs/studies/roa.md, "Tolerances").

Draws the samples of a `lbcs sweep` config as the sweep does, integrates each once at every rtol of
``--rtols`` (atol scaled with it, the config's atol/rtol ratio kept; ``max_steps`` twice the
config's, as a partner gets), and for every pair (run at r, partner at the next tighter rtol of the
list: r/10 for decades, as :func:`lbcs_jax.simulate.verification_partner` pairs them) computes the
rows ``verify = true`` gives (:func:`lbcs_jax.simulate.verify_trajectories`,
:func:`lbcs_jax.sweep.trajectory_row`) and their answers (:func:`lbcs_jax.sweep.question_answers`) at
each ``--verify-L-rtol``. Prints per pair the yes / no / unresolved counts, steps and seconds (run +
partner), and the answers that differ from the first pair's (the config's rtol): lost, gained, and
contradicted (another pair, or a run at some rtol unverified, answers the other way) — which is how a
loose pair whose two runs agree on a wrong answer shows up. ``--plot FILE`` draws the relay of three samples.

    python studies/roa_tolerances.py studies/configs/roa_table1.toml --rtols 1e-6 1e-7 1e-8 1e-9   # ≈ 9 min, one thread
"""

import argparse
import time

import jax
import numpy as np

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.simulate import verification_partner, verify_trajectories
from lbcs_jax.sweep import SweepResult, question_answers, trajectory_row
from lbcs_jax.sweep_config import build_inputs, read_toml, validate_config

_verify = jax.jit(verify_trajectories, static_argnames=("sa", "sb"))
_row = jax.jit(trajectory_row, static_argnames=("settings",))


def _answers(rows, t1: float) -> dict:
    """:func:`~lbcs_jax.sweep.question_answers` of per-sample :class:`~lbcs_jax.sweep.SweepResult` rows."""
    return question_answers(SweepResult(*(np.stack(f) for f in zip(*rows, strict=True))), t1)


def settings_at(s, rtol: float):
    """The config's settings ``s`` at ``rtol`` (atol scaled with it, the atol/rtol ratio kept)."""
    return s._replace(rtol=rtol, atol=rtol * s.atol / s.rtol)


def runs_at(x0s, params, t1: float, s, rtols) -> dict:
    """Every sample integrated once at each rtol.

    Args:
        x0s: initial states (n, 12); params: the scenario's Params; t1: horizon, s.
        s: the config's Settings (a crossing solver); rtols: the rtols, each run with
            :func:`settings_at` and twice ``s.max_steps`` (a partner's cap: one run serves as both).

    Returns:
        ``{rtol: (trajectories (list of n), seconds)}``.
    """
    out = {}
    for r in rtols:
        sr = settings_at(s, r)._replace(max_steps=2 * s.max_steps)
        t = time.perf_counter()
        trajs = [jax.device_get(lb.simulate(x0, params, t1, settings=sr)) for x0 in x0s]
        out[r] = (trajs, time.perf_counter() - t)
    return out


def over_cap(runs: dict, rtol: float, s) -> list[int]:
    """Samples whose run at ``rtol`` took more than ``s.max_steps`` steps: a sweep's run (capped at
    ``max_steps``, only its partner gets twice that) would have stopped there, so their answers here
    are a longer run's."""
    return [j for j, a in enumerate(runs[rtol][0]) if int(a.num_steps) > s.max_steps]


def alone_answers(runs: dict, rtol: float, params, s, *, t1: float) -> dict:
    """The answers (:func:`~lbcs_jax.sweep.question_answers`: ``{question: (yes (n,), no (n,))}``) of the
    runs at ``rtol`` unverified, as ``verify = false`` gives them."""
    rows = [jax.device_get(_row(a, params, settings_at(s, rtol))) for a in runs[rtol][0]]
    return _answers(rows, t1)


def pair_answers(runs: dict, run_rtol: float, partner_rtol: float, params, s, *, t1: float, verify_L_rtol: float):
    """The answers of the runs at ``run_rtol`` verified by those at ``partner_rtol`` as ``verify = true``
    does (:func:`~lbcs_jax.simulate.verify_trajectories`, then the sweep's row), ``{question: (yes, no)}``.

    The partner must be what :func:`~lbcs_jax.simulate.verification_partner` gives the run (the crossing
    solver at 10× tighter tolerances; ``SystemExit`` otherwise); its runs were integrated at
    :func:`settings_at` ``partner_rtol``, whose atol can differ from the partner's by an ulp.
    """
    sa = settings_at(s, run_rtol)._replace(verify_L_rtol=verify_L_rtol)
    sb = verification_partner(sa)
    if sb.solver != s.solver or not np.isclose(sb.rtol, partner_rtol, rtol=1e-9, atol=0.0):
        raise SystemExit(f"error: the partner of rtol {run_rtol:g} is {sb.solver} at {sb.rtol:g}, not {partner_rtol:g}")
    pairs = zip(runs[run_rtol][0], runs[partner_rtol][0], strict=True)
    rows = [jax.device_get(_row(_verify(a, b, params, sa, sb), params, sa)) for a, b in pairs]
    return _answers(rows, t1)


def _counts(q: dict) -> str:
    """'question yes/no/unresolved | …' for one set of answers."""
    return " | ".join(f"{k} {int(y.sum())}/{int(n.sum())}/{y.size - int((y | n).sum())}" for k, (y, n) in q.items())


def _changes(ref: dict, q: dict, seen: dict) -> list[str]:
    """Per question and answer: samples lost and gained against ``ref``, and answers that another pair,
    or a run alone, answers the other way (``seen``: their answers)."""
    lines = []
    for k, (yes, no) in q.items():
        for i, name, mine in ((0, "yes", yes), (1, "no", no)):
            lost = np.flatnonzero(ref[k][i] & ~mine).tolist()
            gained = np.flatnonzero(mine & ~ref[k][i]).tolist()
            against = np.zeros_like(mine)
            for other in seen.values():
                against |= mine & other[k][1 - i]
            bad = np.flatnonzero(against).tolist()
            if lost or gained or bad:
                lines.append(f"    {k} {name}: lost {lost}, gained {gained}, contradicted {bad}")
    return lines


def plot_relay(runs: dict, rtol: float, path: str) -> None:
    """The lateral error and speed along the relay's axis (the larger lateral swing after 5 s, or the
    second half of a shorter run) of the three samples with the largest L at the end, and L against its
    value there."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trajs = runs[rtol][0]
    tau = np.asarray(lb.scenario(1).params.target.tau)
    pick = np.argsort([-float(np.asarray(t.L)[-1]) for t in trajs])[:3]
    fig, ax = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for j in pick:
        tr = trajs[j]
        ts, xs, L = np.asarray(tr.ts), np.asarray(tr.xs), np.asarray(tr.L)
        late = ts >= min(5.0, 0.5 * ts[-1])
        k = int(np.argmax(np.max(np.abs(xs[late, 0:2] - tau[0:2]), axis=0)))
        e = xs[:, k] - tau[k]
        ax[0].plot(ts, e, lw=1, label=f"sample {j} ({'xy'[k]})")
        ax[1].plot(ts, xs[:, 6 + k], lw=1)
        ax[2].plot(ts[late], L[late] - L[late][0], lw=1)
    ax[0].set_ylabel("lateral error, m")
    ax[1].set_ylabel("its speed, m/s")
    ax[2].set_ylabel("L − L(5 s)")
    ax[2].set_xlabel("t, s")
    ax[0].legend(fontsize=8, loc="upper right")
    ax[0].set_title(f"Table 1 ROA relay (rtol {rtol:g}): a triangle wave through the target at the speed bound")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="a lbcs sweep config (TOML)")
    ap.add_argument("--rtols", type=float, nargs="+", default=[1e-6, 1e-7, 1e-8, 1e-9])
    ap.add_argument("--verify-L-rtol", type=float, nargs="+", default=[1e-3], dest="verify_L_rtol")
    ap.add_argument("--n", type=int, default=None, help="samples (default: the config's)")
    ap.add_argument("--t1", type=float, default=None, help="horizon, s (default: the config's)")
    ap.add_argument("--plot", default=None, metavar="FILE", help="draw the relay of the second-tightest rtol")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    cfg = read_toml(args.config)
    cfg.update({k: v for k, v in (("n", args.n), ("t1", args.t1)) if v is not None})
    cfg = validate_config(cfg)
    if cfg["gains"]:
        raise SystemExit("error: configs with sampled gains are not supported here")
    sc, _, _, x0s, _ = build_inputs(cfg)
    s, t1 = cfg["settings"], cfg["t1"]
    rtols = sorted(set(args.rtols), reverse=True)
    runs = runs_at(x0s, sc.params, t1, s, rtols)
    for r in rtols:
        steps = sum(int(t.num_steps) for t in runs[r][0])
        long = over_cap(runs, r, s) if r != rtols[-1] else []  # the tightest is only a partner
        note = f"; over the run's cap of {s.max_steps} (a sweep would stop them): {long}" if long else ""
        print(f"rtol {r:g}: {steps:.3e} steps, {runs[r][1]:.0f} s{note}", flush=True)
    pairs = list(zip(rtols[:-1], rtols[1:], strict=True))  # each run with the next tighter one
    pairs = sorted(pairs, key=lambda p: abs(np.log10(p[0]) - np.log10(s.rtol)))  # the config's pair first
    answers = {}
    alone = {("alone", r): alone_answers(runs, r, sc.params, s, t1=t1) for r in rtols}
    for vl in args.verify_L_rtol:
        verified = {p: pair_answers(runs, *p, sc.params, s, t1=t1, verify_L_rtol=vl) for p in pairs}
        seen = {**verified, **alone}
        ref = verified[pairs[0]]
        for p, q in verified.items():
            cost = sum(int(t.num_steps) for r in p for t in runs[r][0])
            wall = runs[p[0]][1] + runs[p[1]][1]
            print(f"run {p[0]:g}, partner {p[1]:g}, verify_L_rtol {vl:g}: {cost:.3e} steps, {wall:.0f} s; {_counts(q)}")
            for line in _changes(ref, q, seen):
                print(line)
            answers[(p, vl)] = q
    if args.plot:
        plot_relay(runs, rtols[-2] if len(rtols) > 1 else rtols[0], args.plot)
    return answers


if __name__ == "__main__":
    main()
