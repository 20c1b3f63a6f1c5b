"""Command-line interface: ``lbcs simulate | certify | reproduce | sweep | tune``.

Run ``lbcs --help`` or ``lbcs COMMAND --help``.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .params import STATE_NAMES, scenario
from .simulate import OUTCOMES, SOLVERS, Settings, simulate

_DEF = Settings()


def _add_settings_args(p: argparse.ArgumentParser, defaults: Settings = _DEF, formulation: bool = True) -> None:
    g = p.add_argument_group("numerics (see README: outcome labels)")
    g.add_argument(
        "--solver", choices=sorted(SOLVERS), default=defaults.solver, help="diffrax solver (default %(default)s)"
    )
    g.add_argument("--rtol", type=float, default=defaults.rtol, help="relative tolerance (default %(default)g)")
    g.add_argument("--atol", type=float, default=defaults.atol, help="absolute tolerance (default %(default)g)")
    g.add_argument("--max-steps", type=int, default=defaults.max_steps, help="solver step cap (default %(default)d)")
    g.add_argument("--n-save", type=int, default=defaults.n_save, help="number of saved times (default %(default)d)")
    if formulation:
        g.add_argument(
            "--formulation",
            choices=("barrier", "natural"),
            default=defaults.formulation,
            help="coordinates (default %(default)s)",
        )


def _settings_from(args, defaults: Settings = _DEF) -> Settings:
    return defaults._replace(
        formulation=getattr(args, "formulation", defaults.formulation),
        solver=args.solver,
        rtol=args.rtol,
        atol=args.atol,
        max_steps=args.max_steps,
        n_save=args.n_save,
    )


def cmd_simulate(args) -> int:
    sc = scenario(args.scenario, t1=args.t1 if args.t1 is not None else 300.0)
    settings = _settings_from(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"simulating {sc.name} over [0, {sc.t1:g}] s with {settings.solver} (rtol={settings.rtol:g}) ...")
    t_start = time.perf_counter()
    traj = simulate(sc.x0, sc.params, sc.t1, settings=settings)
    traj.outcome.block_until_ready()
    wall = time.perf_counter() - t_start
    label = traj.label
    np.savez(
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
        "wall_time_s_including_compile": wall,
        "settings": settings._asdict(),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    from .plotting import plot_trajectory

    fig = plot_trajectory(traj, sc.params, title=sc.name)
    fig.savefig(out / "trajectory.png", dpi=110)
    print(f"outcome: {label}  (t_end={float(traj.t_end):.6g} s, steps={int(traj.num_steps)}, wall={wall:.1f} s)")
    print(f"wrote {out / 'trajectory.npz'}, {out / 'summary.json'}, {out / 'trajectory.png'}")
    return 0


def cmd_certify(args) -> int:
    from .certify import certificate_report, certify, modes

    kw = {} if args.angle_max is None else {"angle_max": tuple(args.angle_max)}
    sc = scenario(args.scenario, t1=args.t1, **kw)
    cert = certify(sc.x0, sc.params, t1=sc.t1)
    md = modes(sc.params)
    print(f"{sc.name}: what L proves for every trajectory from the paper's initial state (no integration)")
    print(certificate_report(cert, md))
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        payload = {
            "scenario": args.scenario,
            "t1": sc.t1,
            "angle_max": np.asarray(sc.params.limits.angle_max).tolist(),
            "certificate": cert.as_dict(),
            "modes": md.as_dict(),
        }
        tmp = out / "certificate.json.tmp"
        tmp.write_text(json.dumps(payload, indent=2, allow_nan=False))
        tmp.replace(out / "certificate.json")  # atomic: no half-written file
        print(f"wrote {out / 'certificate.json'}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import ANGLE_SETS, REPRODUCE_SETTINGS, reproduce

    settings = _settings_from(args, REPRODUCE_SETTINGS)
    sets = ANGLE_SETS if args.angle_sets == "all" else {"default": ANGLE_SETS["default"]}
    t = time.perf_counter()
    payload = reproduce(args.out, t1=args.t1, settings=settings, angle_sets=sets)
    print(f"done in {time.perf_counter() - t:.1f} s")
    for n, rows in payload["claims"].items():
        print(f"scenario {n}: " + ", ".join(f"{r['key']}={r['verdict']}" for r in rows))
    return 0


def cmd_sweep(args) -> int:
    from .sweep_config import load_config, run_config

    cfg = load_config(args.config)
    summary = run_config(cfg, args.out, progress=not args.no_progress, workers=args.workers)
    frac = summary["roa_fraction"]
    shown = "n/a" if frac is None else f"{frac:.4f} [{summary['ci_low']:.4f}, {summary['ci_high']:.4f}]"
    print(f"n={summary['n']} attracted fraction of resolved samples: {shown}; unresolved: {summary['n_unresolved']}")
    for q, a in summary.get("questions", {}).items():
        if isinstance(a, dict):
            f = "n/a" if a["fraction"] is None else f"{a['fraction']:.4f} [{a['ci_low']:.4f}, {a['ci_high']:.4f}]"
            print(f"  {q} by t1: yes {a['n_yes']}, no {a['n_no']}, unresolved {a['n_unresolved']}; fraction {f}")
    print(f"{summary['samples_per_s']:.2f} samples/s; wrote {args.out}/samples.npz, summary.json, summary.csv, figures")
    return 0


def _g(v) -> str:
    return "n/a" if v is None else f"{v:.6g}"


def cmd_tune(args) -> int:
    from .tune_config import load_tune_config, run_gradient_check, run_tune_config

    cfg = load_tune_config(args.config)
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if not args.fd_step > 0:
        raise ValueError(f"--fd-step must be > 0, got {args.fd_step}")
    if args.steps is not None:
        cfg["optimizer"]["steps"] = args.steps
    if args.check_grad:
        c = run_gradient_check(cfg, args.out, step=args.fd_step)
        print(f"{'parameter':10s} {'autodiff':>14s} {'finite diff':>14s}")
        for name, g, f in zip(c["names"], c["grad"], c["fd_richardson"], strict=True):
            print(f"{name:10s} {g:+14.6e} {f:+14.6e}")
        ok = c["n_trusted"] == c["n"] and not c["trusted_changed"] and c["rel_err"] <= args.grad_tol
        print(
            f"rel_err={_g(c['rel_err'])} (tolerance {args.grad_tol:g}), fd_consistency={_g(c['fd_consistency'])}, "
            f"trusted samples {c['n_trusted']}/{c['n']}; wrote {args.out}/grad_check.json"
        )
        return 0 if ok else 1
    r = run_tune_config(cfg, args.out, progress=not args.no_progress)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lbcs",
        description=(
            "Analyse the Lyapunov-based Control Scheme for quadrotors (Raj et al., IEEE Access 2020). "
            "Every trajectory is labelled with an honest outcome: converged, not_converged, left_domain, "
            "lyapunov_increase, max_steps, nonfinite or solver_failed (see README)."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser(
        "simulate",
        help="simulate one of the paper's scenarios and write trajectory.npz, summary.json, trajectory.png",
        description=(
            "Integrate the closed loop (eq. 31, sign-corrected) for the paper's Table 1 or Table 2 scenario. "
            "Writes DIR/trajectory.npz (ts, xs in the order x,y,z,phi,theta,psi,v,w,u,q,p,r, L, valid, "
            "outcome), DIR/summary.json and DIR/trajectory.png."
        ),
    )
    p.add_argument("--scenario", type=int, choices=(1, 2), required=True, help="paper scenario (Table 1 or 2)")
    p.add_argument("--t1", type=float, default=None, help="horizon in s (default 300, as in the paper's figures)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    _add_settings_args(p)
    p.set_defaults(func=cmd_simulate)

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

    from .reproduce import REPRODUCE_SETTINGS as R

    p = sub.add_parser(
        "reproduce",
        help="run scenarios 1 and 2 and write the claims table, trajectories and figures",
        description=(
            "Simulate the paper's scenarios 1 and 2 (barrier formulation) and check each claim of the paper "
            "against the measurements. Writes DIR/scenario1.npz, DIR/scenario2.npz (ts, xs, L, outcome), "
            "DIR/claims.md, DIR/claims.json and figures DIR/scenario{1,2}_{path,states,inputs}.png. With "
            "--angle-sets all (default) the verdicts are repeated for three choices of (phi_max, theta_max, "
            "psi_max). Takes a few minutes on 2 cores."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--t1", type=float, default=300.0, help="horizon in s (default %(default)g)")
    p.add_argument(
        "--angle-sets", choices=("all", "default"), default="all", help="angle-limit choices to run (default all)"
    )
    _add_settings_args(p, R, formulation=False)
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "sweep",
        help="Monte-Carlo sweep over initial states and gains from a TOML config (ROA estimate)",
        description=(
            "Run a batched sweep described by CONFIG.toml (schema in the README; examples in studies/configs/). "
            "Writes DIR/samples.npz (inputs and per-sample results), DIR/summary.json, DIR/summary.csv and "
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
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "tune",
        help="tune gains (default δ) by gradient descent through the ODE solve, from a TOML config",
        description=(
            "Tune the gain groups named in CONFIG.toml (schema in lbcs_jax/tune_config.py and the README; example "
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
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:  # invalid user input: one clear line, no traceback
        print(f"lbcs: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
