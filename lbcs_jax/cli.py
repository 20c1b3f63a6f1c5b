"""Command-line interface: ``lbcs simulate | certify | reproduce | sweep | merge | tune``.

Run ``lbcs --help`` or ``lbcs COMMAND --help``.

Every expected error is one line on stderr, ``lbcs: error: ...``, and a distinct exit status:

- 0: success;
- 1: ``lbcs tune --check-grad`` found the gradient and finite differences in disagreement;
- 2: bad input: a bad option, an unreadable or invalid config file (the line names the file and
  the key), a value out of range, a run too large for this machine's memory; for ``lbcs merge``,
  shard folders that are not the finished, undamaged shards of one sweep, each exactly once;
- 3: partial result: ``lbcs sweep`` computed only some of the samples (only ``summary.json``, with
  ``complete: false``, is written; rerunning the same command resumes);
- 4: OS error: the output folder cannot be created or written (checked with a probe file before
  any integration), a file cannot be written, out of memory;
- 130: interrupted (Ctrl-C); finished sweep chunks and tuning checkpoints are kept;
- 143: terminated (SIGTERM: what SLURM sends on ``scancel`` and at the time limit), kept as for
  Ctrl-C; rerunning the same command resumes.

Numeric options must be finite (``--t1 inf`` is refused). A folder this run created is removed again
when the run fails and leaves it empty. JSON files (``summary.json``, ``certificate.json``,
``result.json``, ``grad_check.json``) are strict JSON, with ``null`` for NaN and ±inf, and every
file is written atomically (a temporary file, then ``os.replace``).
"""

import argparse
import signal
import sys
import threading
import time
import warnings

import numpy as np

from .cli_options import add_settings_args, check_t1, opt_number, settings_from
from .compile_cache import CACHE_ENV as CACHE_ENV  # re-exported: lbcs_jax.cli's names as before
from .compile_cache import compile_cache_dir as compile_cache_dir
from .compile_cache import enable_compile_cache
from .params import STATE_NAMES, scenario
from .reproduce import REPRODUCE_SETTINGS
from .simulate import OUTCOMES, SIMULATE_SETTINGS, simulate
from .store import atomic_savez, provenance
from .sweep_config import (
    check_int,
    prepare_out_dir,
    remove_empty_dirs,
    write_json,
)

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT, EXIT_PARTIAL, EXIT_OS_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143, the status a shell reports for a process SIGTERM ended
_EPILOG = (
    "exit status: 0 success; 1 'tune --check-grad' disagreement; 2 bad input (option, config file, value; "
    "'merge': folders that are not the shards of one sweep); "
    "3 partial result ('sweep' computed only some samples: rerun to resume); 4 OS error (output folder not "
    "writable, a file cannot be written, out of memory); 130 interrupted; 143 terminated (SIGTERM). Errors are "
    "one line 'lbcs: error: ...'. JSON output is strict: NaN and infinities are written as null."
)


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line (exit status 2)."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"lbcs: error: {message} (see '{self.prog} --help')\n")


def _out_dir(args, flag: str = "--out"):
    """Create (if needed) and probe the output folder before any integration; record what was created."""
    if not str(args.out).strip():
        raise ValueError(f"option {flag!r}: must name an output folder, got {args.out!r}")
    return prepare_out_dir(args.out, getattr(args, "_created", None))


def _load(loader, path):
    """A config file through ``loader``; a file that cannot be read is bad input (exit status 2)."""
    try:
        return loader(path)
    except OSError as exc:
        raise ValueError(f"cannot read config file {str(path)!r}: {exc.strerror or exc}") from None


def explain_outcome(traj, params) -> str:
    """One or two sentences on what a scenario run's label means, for a reader who has not read the docs."""
    text = _explain_label(traj, params)
    n = int(traj.n_modelled)
    if n and traj.label in ("converged", "not_converged"):
        text += (
            f" The lateral motion inside {n} target crossing(s) is the mirror model's, from t = "
            f"{float(traj.modelled_from):.6g} s on (the lateral energy by the mirror law, the phase modelled; "
            "docs/numerics.md, sections 2 and 5)."
        )
    return text


def _explain_label(traj, params) -> str:
    label, t_end = traj.label, float(traj.t_end)
    d = float(traj.final_distance)
    speed = float(np.max(np.abs(np.asarray(traj.x_end)[6:9])))
    if label == "converged":
        return f"it ends at rest within r_τ = {float(params.target.radius):g} m of the target ({d:.3g} m away)."
    if label == "not_converged":
        return (
            f"integrated to t1 = {t_end:g} s, where it is {d:.3g} m from the target moving at "
            f"{speed:.3g} m/s: not at rest there (docs/numerics.md: what the gains do after the arrival)."
        )
    if label == "unresolved" and int(traj.n_modelled):
        return (
            f"the mirror model cannot answer this run: a passage broke its premise or the run ends inside a ball "
            f"(t_end = {t_end:g} s; docs/numerics.md, section 2)."
        )
    if label == "max_steps":
        return f"the solver used up its step cap at t = {t_end:.7g} s; raise --max-steps or see docs/numerics.md."
    return f"the run stopped at t = {t_end:.7g} s and is not trusted past it (docs/guide.md: outcome labels)."


def cmd_simulate(args) -> int:
    check_t1(args.t1)
    sc = scenario(args.scenario, t1=args.t1 if args.t1 is not None else 300.0)
    settings = settings_from(args, SIMULATE_SETTINGS)  # lb.simulate's defaults
    out = _out_dir(args)
    print(f"simulating {sc.name} over [0, {sc.t1:g}] s with {settings.solver} (rtol={settings.rtol:g}) ...")
    t_start = time.perf_counter()
    traj = simulate(sc.x0, sc.params, sc.t1, settings=settings)
    traj.outcome.block_until_ready()
    wall = time.perf_counter() - t_start
    label = traj.label
    atomic_savez(
        out / "trajectory.npz",
        ts=np.asarray(traj.ts),
        xs=np.asarray(traj.xs),
        L=np.asarray(traj.L),
        valid=np.asarray(traj.valid),
        outcome=np.asarray(label),
        state_names=np.asarray(STATE_NAMES),
    )
    e_end = np.asarray(traj.x_end)[:3] - np.asarray(sc.params.target.tau)
    summary = {
        "scenario": args.scenario,
        "outcome": label,
        "provenance": provenance(),
        "outcome_labels": list(OUTCOMES),
        "t1": sc.t1,
        "t_end": float(traj.t_end),
        "event_time": None if np.isnan(float(traj.event_time)) else float(traj.event_time),
        "final_distance_m": float(np.linalg.norm(e_end)),
        "x_end": [float(v) for v in np.asarray(traj.x_end)],
        "max_L_rise": float(traj.max_L_rise),
        "min_margin": float(traj.min_margin),
        "num_steps": int(traj.num_steps),
        "num_accepted": int(traj.num_accepted),
        "num_rejected": int(traj.num_rejected),
        "solver_result": int(traj.solver_result),
        "n_modelled": int(traj.n_modelled),
        "modelled_from": None if np.isnan(float(traj.modelled_from)) else float(traj.modelled_from),
        "wall_time_s_including_compile": wall,
        "settings": settings._asdict(),
    }
    write_json(out / "summary.json", summary)
    from .plotting import plot_trajectory

    fig = plot_trajectory(traj, sc.params, title=sc.name)
    fig.savefig(out / "trajectory.png", dpi=110)
    print(f"outcome: {label}  (t_end={float(traj.t_end):.6g} s, steps={int(traj.num_steps)}, wall={wall:.1f} s)")
    print(f"  {explain_outcome(traj, sc.params)}")
    print(f"wrote {out / 'trajectory.npz'}, {out / 'summary.json'}, {out / 'trajectory.png'}")
    return 0


def cmd_certify(args) -> int:
    from .certify import certificate_report, certify, modes

    check_t1(args.t1)
    if args.angle_max is not None:
        for v in args.angle_max:
            opt_number(v, "--angle-max", gt=0)
    kw = {} if args.angle_max is None else {"angle_max": tuple(args.angle_max)}
    sc = scenario(args.scenario, t1=args.t1, **kw)
    out = None if args.out is None else _out_dir(args)
    cert = certify(sc.x0, sc.params, t1=sc.t1)
    try:
        md = modes(sc.params)
    except ValueError as exc:
        if args.angle_max is None:
            raise
        # the barrier terms grow as the limits shrink: the smallest one is what overflows
        raise ValueError(f"option '--angle-max': {min(args.angle_max):g} rad is too small: {exc}") from None
    print(f"{sc.name}: what L proves for every trajectory from the paper's initial state (no integration)")
    print(certificate_report(cert, md))
    if out is not None:
        payload = {
            "scenario": args.scenario,
            "t1": sc.t1,
            "angle_max": np.asarray(sc.params.limits.angle_max).tolist(),
            "certificate": cert.as_dict(),
            "modes": md.as_dict(),
            "provenance": provenance(),
        }
        write_json(out / "certificate.json", payload)  # strict and atomic: no half-written file
        print(f"wrote {out / 'certificate.json'}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import ANGLE_SETS, reproduce

    check_t1(args.t1)
    settings = settings_from(args, REPRODUCE_SETTINGS)
    _out_dir(args)
    sets = ANGLE_SETS if args.angle_sets == "all" else {"default": ANGLE_SETS["default"]}
    t = time.perf_counter()
    payload = reproduce(args.out, t1=args.t1, settings=settings, angle_sets=sets, verify=not args.no_verify)
    print(f"done in {time.perf_counter() - t:.1f} s")
    for n, rows in payload["claims"].items():
        print(f"scenario {n}: " + ", ".join(f"{r['key']}={r['verdict']}" for r in rows))
    return 0


def cmd_sweep(args) -> int:
    from .shard import parse_shard, run_shard
    from .sweep_config import load_config, run_config

    cfg = _load(load_config, args.config)
    if args.workers is not None:
        check_int(args.workers, "--workers", ge=1, label="option")
    shard = None if args.shard is None else parse_shard(args.shard)
    if "implementation" in cfg:  # sampled-data sweep (issue 36): not sharded, not resumable
        if shard is not None:
            raise ValueError("option '--shard': a sampled-data sweep ([implementation]) is not sharded")
        out = _out_dir(args)
        summary = run_config(cfg, out, progress=not args.no_progress)
        print(summary["text"])
        print(f"{summary['wall_time_s']:.1f} s; wrote {out}/samples.npz, summary.json")
        return 0
    out = _out_dir(args)
    if shard is None:
        summary = run_config(cfg, out, progress=not args.no_progress, workers=args.workers)
    else:
        summary = run_shard(cfg, out, shard=shard, progress=not args.no_progress, workers=args.workers)
    if not summary.get("complete", True):
        total = cfg["n"] if shard is None else summary["shard"]["rows"][1] - summary["shard"]["rows"][0]
        print(
            f"lbcs: error: partial result: {summary.get('n', 0)} of {total} samples computed; wrote only "
            f"{out / 'summary.json'} (complete: false), no {'samples.npz' if shard is None else 'shard.npz'}; "
            "rerun the same command to resume",
            file=sys.stderr,
        )
        return EXIT_PARTIAL
    if shard is None:
        _print_summary(summary, f"{out}/samples.npz, samples.csv, summary.json, summary.csv, figures")
        return 0
    lo, hi = summary["shard"]["rows"]
    print(f"shard {shard[0]}/{shard[1]}: samples {lo} .. {hi - 1} of {cfg['n']}")
    _print_summary(summary, f"{out}/shard.npz, summary.json; once all {shard[1]} are done: lbcs merge DIR... --out DIR")
    return 0


def cmd_merge(args) -> int:
    from .shard import merge_shards

    out = _out_dir(args)
    summary = merge_shards(args.dirs, out)
    print(f"merged {summary['merged']['n_shards']} shard(s) of one sweep")
    _print_summary(summary, f"{out}/samples.npz, samples.csv, summary.json, summary.csv, figures")
    return 0


def _print_summary(summary: dict, wrote: str) -> None:
    frac = summary["roa_fraction"]
    shown = "n/a" if frac is None else f"{frac:.4f} [{summary['ci_low']:.4f}, {summary['ci_high']:.4f}]"
    print(f"n={summary['n']} attracted fraction of resolved samples: {shown}; unresolved: {summary['n_unresolved']}")
    if "if_mirror_law" in summary:
        m = summary["if_mirror_law"]
        f = "n/a" if m["roa_fraction"] is None else f"{m['roa_fraction']:.4f} [{m['ci_low']:.4f}, {m['ci_high']:.4f}]"
        print(f"  {summary['n_modelled']} sample(s) modelled (mirror model); counting their labels: {f}")
    for q, a in summary.get("questions", {}).items():
        if isinstance(a, dict):
            f = "n/a" if a["fraction"] is None else f"{a['fraction']:.4f} [{a['ci_low']:.4f}, {a['ci_high']:.4f}]"
            print(f"  {q} by t1: yes {a['n_yes']}, no {a['n_no']}, unresolved {a['n_unresolved']}; fraction {f}")
    rate = summary.get("samples_per_s")
    shown = "n/a" if rate is None else f"{rate:.2f}"
    print(f"{shown} samples/s; wrote {wrote}")


def _g(v) -> str:
    return "n/a" if v is None else f"{v:.6g}"


def cmd_tune(args) -> int:
    from .tune_config import load_tune_config, run_gradient_check, run_tune_config

    cfg = _load(load_tune_config, args.config)
    if args.steps is not None:
        check_int(args.steps, "--steps", ge=1, label="option")
    opt_number(args.fd_step, "--fd-step", gt=0)
    opt_number(args.grad_tol, "--grad-tol", ge=0)
    if args.steps is not None:
        cfg["optimizer"]["steps"] = args.steps
    _out_dir(args)
    if args.check_grad:
        c = run_gradient_check(cfg, args.out, step=args.fd_step)
        print(f"{'parameter':10s} {'autodiff':>14s} {'finite diff':>14s}")
        for name, g, f in zip(c["names"], c["grad"], c["fd_richardson"], strict=True):
            print(f"{name:10s} {g:+14.6e} {f:+14.6e}")
        if "implementation" in cfg:  # the robust objective: no masking, a crossing must not move under the steps
            ok = not c["violated_changed"] and c["rel_err"] <= args.grad_tol
            where = f"violations moved under the steps: {c['violated_changed']}"
        else:
            ok = c["n_trusted"] == c["n"] and not c["trusted_changed"] and c["rel_err"] <= args.grad_tol
            where = f"trusted samples {c['n_trusted']}/{c['n']}"
        print(
            f"rel_err={_g(c['rel_err'])} (tolerance {args.grad_tol:g}), fd_consistency={_g(c['fd_consistency'])}, "
            f"{where}; wrote {args.out}/grad_check.json"
        )
        return 0 if ok else 1
    r = run_tune_config(cfg, args.out, progress=not args.no_progress)
    if "implementation" in cfg:
        return _print_robust_tune(r, args.out)
    i, b = r["initial"], r["best"]
    print(f"stopped: {r['stopped']} after {r['steps']} steps in {r['wall_time_s']:.1f} s; best step {b['step']}")
    print(f"held-out loss {_g(i['heldout_loss'])} -> {_g(b['heldout_loss'])}")
    print(f"training loss {_g(i['train_loss'])} -> {_g(b['train_loss'])}")
    print(f"held-out masked samples {i['n_masked']} -> {b['n_masked']}")
    print(f"held-out median reach time {_g(i['reach_time_median'])} -> {_g(b['reach_time_median'])} s")
    print(f"held-out median first entry into r_tau {_g(i['entry_time_median'])} -> {_g(b['entry_time_median'])} s")
    for g in b["gains"]:
        print(f"{g}: {i['gains'][g]} -> {[float(f'{v:.6g}') for v in b['gains'][g]]}")
    print(f"wrote {args.out}/result.json, loss.png, gains.png, before_after.png")
    return 0


def _print_robust_tune(r: dict, out) -> int:
    """What ``lbcs tune`` prints for a run through the implemented loop."""
    i, b = r["initial"]["heldout"], r["best"]["heldout"]
    print(
        f"stopped: {r['stopped']} after {r['steps']} steps in {r['wall_time_s']:.1f} s; best step {r['best']['step']}"
    )
    print(f"held-out robust loss {_g(i['loss'])} -> {_g(b['loss'])}")
    print(f"held-out worst robust margin {_g(i['worst_margin'])} -> {_g(b['worst_margin'])}")
    print(f"held-out violated runs {i['n_violated']}/{i['n_runs']} -> {b['n_violated']}/{b['n_runs']}")
    for g, v in r["best"]["gains"].items():
        print(f"{g}: {r['initial']['gains'][g]} -> {[float(f'{x:.6g}') for x in v]}")
    print(f"wrote {out}/result.json")
    return 0


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lbcs_jax")
    except PackageNotFoundError:  # run from a source tree that is not installed
        import lbcs_jax

        return getattr(lbcs_jax, "__version__", "unknown")


def _add_simulate(sub) -> None:
    """The ``lbcs simulate`` subcommand."""
    p = sub.add_parser(
        "simulate",
        help="simulate one of the paper's scenarios and write trajectory.npz, summary.json, trajectory.png",
        description=(
            "Integrate the closed loop (eq. 31, sign-corrected) for the paper's Table 1 or Table 2 scenario. "
            "Writes DIR/trajectory.npz (ts, xs in the order x,y,z,phi,theta,psi,v,w,u,q,p,r, L, valid, "
            "outcome), DIR/summary.json and DIR/trajectory.png. The default numerics are lbcs reproduce's: "
            "the crossing solver, which integrates through the target crossings over the whole horizon "
            "(docs/numerics.md; about 2-3 minutes for 300 s)."
        ),
    )
    p.add_argument("--scenario", type=int, choices=(1, 2), required=True, help="paper scenario (Table 1 or 2)")
    p.add_argument("--t1", type=float, default=None, help="horizon in s (default 300, as in the paper's figures)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    add_settings_args(p, SIMULATE_SETTINGS)
    p.set_defaults(func=cmd_simulate)


def _add_certify(sub) -> None:
    """The ``lbcs certify`` subcommand."""
    p = sub.add_parser(
        "certify",
        help="print what the Lyapunov function proves for a scenario (bands, trap, settle/reach time bounds, modes)",
        description=(
            "Certificates that need no integration (docs/certificates.md): the band L0 - R t <= L(t) <= L0, the trap "
            "radius, the margins' floors, the earliest time any trajectory can be settled or reach the target "
            "sphere, and the linear modes at the target. With --out DIR, also writes DIR/certificate.json."
        ),
    )
    p.add_argument("--scenario", type=int, choices=(1, 2), required=True, help="paper scenario (Table 1 or 2)")
    p.add_argument("--t1", type=float, default=300.0, help="horizon in s (default %(default)g)")
    p.add_argument(
        "--angle-max", type=float, nargs=3, default=None, metavar=("PHI", "THETA", "PSI"), help="angle limits, rad"
    )
    p.add_argument("--out", default=None, metavar="DIR", help="also write DIR/certificate.json")
    p.set_defaults(func=cmd_certify)


def _add_reproduce(sub) -> None:
    """The ``lbcs reproduce`` subcommand."""
    p = sub.add_parser(
        "reproduce",
        help="run scenarios 1 and 2 and write the claims table, trajectories and figures",
        description=(
            "Simulate the paper's scenarios 1 and 2 (barrier formulation) and check each claim of the paper "
            "against the measurements. Writes DIR/scenario1.npz, DIR/scenario2.npz (ts, xs, L, outcome), "
            "DIR/claims.md, DIR/claims.json and figures DIR/scenario{1,2}_{path,states,inputs}.png. With "
            "--angle-sets all (default) the verdicts are repeated for three choices of (phi_max, theta_max, "
            "psi_max). Every run is checked by a second integration at 10x tighter tolerances (--no-verify skips it): "
            "where the two part the run is unresolved and the claims use the part before. Takes about 21 minutes "
            "on one core (scenario 2 crosses the target in a lateral relay: 2.5e7-6e7 steps a run, twice that "
            "for its partner)."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--t1", type=float, default=300.0, help="horizon in s (default %(default)g)")
    p.add_argument(
        "--angle-sets", choices=("all", "default"), default="all", help="angle-limit choices to run (default all)"
    )
    p.add_argument(
        "--no-verify",
        action="store_true",
        help="skip the second integration at 10x tighter tolerances that checks every run (about 2.5x faster; "
        "without it a run is not labelled unresolved where it is not converged)",
    )
    add_settings_args(p, REPRODUCE_SETTINGS, formulation=False)
    p.set_defaults(func=cmd_reproduce)


def _add_sweep(sub) -> None:
    """The ``lbcs sweep`` subcommand."""
    p = sub.add_parser(
        "sweep",
        help="Monte-Carlo sweep over initial states and gains from a TOML config (ROA estimate)",
        description=(
            "Run a batched sweep described by CONFIG.toml (schema in docs/guide.md; examples in studies/configs/). "
            "Writes DIR/samples.npz (inputs and per-sample results), DIR/samples.csv (the same rows as a table), "
            "DIR/summary.json, DIR/summary.csv and "
            "figures. Chunks are saved in DIR/chunks as they finish: rerunning the same command resumes."
        ),
    )
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="chunks run at once (default: one per CPU core, at most 8; one per device on an accelerator)",
    )
    p.add_argument(
        "--shard",
        default=None,
        metavar="K/N",
        help="compute only shard K of N (whole chunks) into DIR: DIR/shard.npz, summary.json; join the N "
        "folders with 'lbcs merge' (docs/cluster.md)",
    )
    p.set_defaults(func=cmd_sweep)


def _add_merge(sub) -> None:
    """The ``lbcs merge`` subcommand."""
    p = sub.add_parser(
        "merge",
        help="merge the shard folders of one sweep ('lbcs sweep --shard K/N') into a single run's files",
        description=(
            "Check that the folders DIR... are the N finished shards of one sweep, each exactly once, and write "
            "OUT/samples.npz, OUT/samples.csv, OUT/summary.json, OUT/summary.csv and figures as a single "
            "'lbcs sweep' run would "
            "(the same rows, bit for bit). See docs/cluster.md."
        ),
    )
    p.add_argument("dirs", nargs="+", metavar="DIR", help="shard folders ('lbcs sweep CONFIG --shard K/N --out DIR')")
    p.add_argument("--out", required=True, metavar="OUT", help="output directory (created if missing)")
    p.set_defaults(func=cmd_merge)


def _add_tune(sub) -> None:
    """The ``lbcs tune`` subcommand."""
    p = sub.add_parser(
        "tune",
        help="tune gains (default δ) by gradient descent through the ODE solve, from a TOML config "
        "(with an [implementation] table: through the implemented loop, on the robust objective)",
        description=(
            "Tune the gain groups named in CONFIG.toml (schema in lbcs_jax/tune_config.py and docs/guide.md; example "
            "studies/configs/tune_delta.toml) with optax on a batch of training starts, keeping as best the step "
            "with the fewest untrusted (masked) held-out starts, then the lowest held-out loss. "
            "Writes DIR/result.json (initial/best/final gains and losses, per-step history), "
            "DIR/loss.png, DIR/gains.png, DIR/before_after.png and DIR/checkpoint/ (rerunning resumes). With "
            "--check-grad it only compares the autodiff gradient with finite differences at the initial gains "
            "(DIR/grad_check.json; exit status 1 if they disagree beyond --grad-tol, or if any training start is "
            "untrusted or changes its label under the perturbations)."
        ),
    )
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--steps", type=int, default=None, help="override optimizer.steps")
    p.add_argument("--check-grad", action="store_true", help="check the gradient against finite differences")
    p.add_argument(
        "--fd-step", type=float, default=1e-3, help="finite-difference step in log-gain (default %(default)g)"
    )
    p.add_argument(
        "--grad-tol", type=float, default=1e-4, help="relative tolerance of --check-grad (default %(default)g)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="lbcs",
        epilog=_EPILOG,
        description=(
            "Analyse the Lyapunov-based Control Scheme for quadrotors (Raj et al., IEEE Access 2020). "
            "Every trajectory is labelled with an honest outcome: converged, not_converged, left_domain, "
            "lyapunov_increase, max_steps, nonfinite or solver_failed (see docs/guide.md, outcome labels)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"lbcs_jax {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_simulate, _add_certify, _add_reproduce, _add_sweep, _add_merge, _add_tune):
        add(sub)
    for p in sub.choices.values():
        p.epilog = _EPILOG
    return parser


def _error(msg, code: int) -> int:
    print("lbcs: error: " + " ".join(str(msg).splitlines()), file=sys.stderr)
    return code


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    # e.g. a damaged sweep chunk being recomputed: one line, like the errors
    print(f"lbcs: warning: {message}", file=sys.stderr if file is None else file)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM while :func:`main` runs: unwinds as Ctrl-C does."""


def _on_sigterm(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process at once
    raise Terminated


def main(argv=None) -> int:
    """Run the CLI; return the exit status (see the module docstring). Expected errors are one line."""
    parser = build_parser()
    args = parser.parse_args(argv)
    enable_compile_cache()
    args._created = []  # output folders this run created: removed again if the run fails and they stay empty
    rc = EXIT_BAD_INPUT
    # SIGTERM (scancel, a batch system's time limit) ends the run as Ctrl-C does: one line, files kept
    handler = (
        signal.signal(signal.SIGTERM, _on_sigterm) if threading.current_thread() is threading.main_thread() else None
    )
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            rc = args.func(args)
    except KeyboardInterrupt as exc:
        resume = "; rerun the same command to resume" if args.command in ("sweep", "tune") else ""
        if isinstance(exc, Terminated):
            rc = _error("terminated (SIGTERM)" + resume, EXIT_TERMINATED)
        else:
            rc = _error("interrupted" + resume, EXIT_INTERRUPTED)
    except ValueError as exc:  # invalid user input (tomllib errors are ValueErrors too)
        rc = _error(str(exc) or type(exc).__name__, EXIT_BAD_INPUT)
    except OSError as exc:  # the file system: folder not writable, an existing file, disk full, ...
        rc = _error(str(exc) or type(exc).__name__, EXIT_OS_ERROR)
    except MemoryError:
        rc = _error("out of memory", EXIT_OS_ERROR)
    finally:
        if handler is not None:
            signal.signal(signal.SIGTERM, handler)
        if rc != EXIT_OK:
            remove_empty_dirs(args._created)
    return rc


if __name__ == "__main__":
    sys.exit(main())
