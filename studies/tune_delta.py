"""Tuning study: δ of the Table 1 set-up over starts around the target (issue 5).

1. Smoothness scan: the training loss, the masked (untrusted) count and the finite-difference
   consistency as δ1 = δ2 sweep from Table 1's values up to 3000 (others at Table 1).
2. The tuning run of studies/configs/tune_delta.toml (the same code as `lbcs tune`):
   before/after numbers on the held-out starts.
3. A small Pareto sweep over the loss weights (tilt, then margin): held-out reach time vs tilt
   after tuning.

    python studies/tune_delta.py --out out_tune --doc docs/studies/tuning.md   # ~10 min on 2 cores
    python studies/tune_delta.py --out /tmp/t --n 2 --steps 1 --scan 2 --pareto 1 --pareto-margin   # smoke
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import lbcs_jax as lb
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.tune import check_gradient, evaluate, unpack_gains
from lbcs_jax.tune_config import build_tune_inputs, load_tune_config, run_tune_config

CONFIG = Path(__file__).parent / "configs" / "tune_delta.toml"
TABLE1_DELTA = np.asarray(lb.make_params().gains.delta)


def scan(cfg, values, n_check):
    """Loss and masked count over δ1 = δ2 = v; gradient checks at the first, a middle and the last v."""
    params, train, _ = build_tune_inputs(cfg)
    rows = []
    check_at = {0, len(values) // 2, len(values) - 1} if n_check else set()
    for i, v in enumerate(values):
        d = TABLE1_DELTA.copy()
        d[:2] = v
        p = unpack_gains(np.log(d), params)
        ev = evaluate(p, train, cfg["t1"], settings=cfg["settings"], weights=cfg["loss"])
        row = {
            "delta12": float(v),
            "loss": ev["loss"],
            "n_masked": ev["n_masked"],
            "n": ev["n"],
            "counts": ev["counts"],
        }
        if i in check_at:
            c = check_gradient(p, train[:n_check], cfg["t1"], settings=cfg["settings"], weights=cfg["loss"])
            row.update(
                rel_err=c["rel_err"],
                fd_consistency=c["fd_consistency"],
                n_check=n_check,
                n_check_trusted=c["n_trusted"],
            )
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def start_check(cfg, n_check):
    """Gradient check at the config's own starting gains."""
    params, train, _ = build_tune_inputs(cfg)
    c = check_gradient(params, train[:n_check], cfg["t1"], settings=cfg["settings"], weights=cfg["loss"])
    row = {k: c[k] for k in ("names", "grad", "fd_richardson", "rel_err", "fd_consistency", "n_trusted", "n")}
    print(json.dumps(row), flush=True)
    return row


def pareto(cfg, weight_sets, steps, out):
    rows = []
    for ws in weight_sets:
        c = {**cfg, "loss": cfg["loss"]._replace(**ws)}
        c["optimizer"] = {**cfg["optimizer"], "steps": steps}
        name = "_".join(f"{k}{v:g}" for k, v in ws.items())
        r = run_tune_config(c, out / f"pareto_{name}", progress=False)
        b = r["best"]
        rows.append(
            {
                "tilt_weight": c["loss"].tilt,
                "margin_weight": c["loss"].margin,
                "steps": steps,
                "delta": b["gains"]["delta"],
                "reach_time_median": b["reach_time_median"],
                "tilt_rms_median": b["tilt_rms_median"],
                "position_term": b["terms"]["position"],
                "margin_term": b["terms"]["margin"],
                "n_masked": b["n_masked"],
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def figures(scan_rows, pareto_rows, out: Path):
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax = fig.add_subplot(1, 2, 1)
    v = np.array([r["delta12"] for r in scan_rows])
    loss = np.array([np.nan if r["loss"] is None else r["loss"] for r in scan_rows])
    ax.semilogx(v, loss, "o-")
    ax.set_xlabel("δ1 = δ2 (others Table 1)")
    ax.set_ylabel("training loss (trusted samples)")
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.semilogx(v, [r["n_masked"] / r["n"] for r in scan_rows], "s-", color="C3")
    ax2.set_xlabel("δ1 = δ2")
    ax2.set_ylabel("fraction of starts masked (untrusted)")
    fig.savefig(out / "tuning_scan.png", dpi=110)
    if pareto_rows:
        fig = Figure(figsize=(5, 4), layout="constrained")
        ax = fig.add_subplot(1, 1, 1)
        for r in pareto_rows:
            if r["reach_time_median"] is not None:
                xy = (r["reach_time_median"], r["tilt_rms_median"])
                ax.plot(*xy, "o", color="C0")
                ax.annotate(f"tilt {r['tilt_weight']:g}, margin {r['margin_weight']:g}", xy, fontsize=7)
        ax.set_xlabel("held-out median reach time to 5 cm (s)")
        ax.set_ylabel("held-out median RMS tilt over T (rad)")
        fig.savefig(out / "tuning_pareto.png", dpi=110)


def _checked(r):
    return f"{r['n_check_trusted']}/{r['n_check']}" if "n_check" in r else ""


def _gains_list(cfg):
    d = cfg["params"].get("delta", list(TABLE1_DELTA))
    return "δ = (" + ", ".join(f"{v:g}" for v in d) + ")"


def _gains(row):
    return ", ".join(f"{v:.4g}" for v in row["gains"]["delta"])


def _f(v, fmt=".4g"):
    return "n/a" if v is None else format(v, fmt)


def write_doc(path: Path, cfg, scan_rows, check, result, pareto_rows, wall):
    i, b = result["initial"], result["best"]
    lines = [
        "# Tuning δ for the Table 1 set-up (issue 5)",
        "",
        f"Generated by `python studies/tune_delta.py --out DIR --doc {path}` (this invocation {wall:.0f} s on a 2-core",
        "machine; tuning runs resume from DIR's checkpoints, their own wall times are below;",
        f"jax {__import__('jax').__version__}). Config: `studies/configs/tune_delta.toml` (T = {cfg['t1']:g} s,",
        f"{cfg['train']['n']} training and {cfg['heldout']['n']} held-out starts, uniform in ±1 m around τ and",
        "±0.3 rad in φ, θ, ψ, at rest; Tsit5, rtol 1e-8, atol 1e-10; forward-mode gradients).",
        "",
        "## 1. Where the loss can be differentiated",
        "",
        "Training loss over δ1 = δ2 (δ3..δ6 at Table 1). `masked` counts starts whose trajectory is",
        "untrustworthy (chatter at the velocity bounds ends in `max_steps` at the 20 000-step cap).",
        "`rel_err` compares forward-mode autodiff with Richardson-extrapolated central differences in",
        "log δ (steps 1e-3, 1e-4); `fd consistency` is how much those two differ relative to the",
        "gradient (where the loss is smooth it is O(step²), well below 1e-3).",
        "",
        "| δ1 = δ2 | loss (trusted only) | masked | checked: trusted/n | rel_err | fd consistency |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in scan_rows:
        lines.append(
            f"| {r['delta12']:.3g} | {_f(r['loss'])} | {r['n_masked']}/{r['n']} | {_checked(r)} "
            f"| {_f(r.get('rel_err'), '.1e')} | {_f(r.get('fd_consistency'), '.1e')} |"
        )
    lines += [
        "",
        "![scan](tuning_scan.png)",
        "",
    ]
    if check:
        lines += [
            f"Gradient check at the tuning run's own start ({_gains_list(cfg)}; {check['n_trusted']}/{check['n']}"
            f" starts trusted): rel_err {_f(check['rel_err'], '.1e')}, fd consistency"
            f" {_f(check['fd_consistency'], '.1e')}.",
            "",
        ]
    lines += [
        "The loss column averages the trusted starts only, so below ~600 its values are over different",
        "subsets and are not comparable with each other.",
        "",
        "With Table 1's δ1 = 0.01, δ2 = 0.05 every training start is masked: the lateral velocities ride",
        "their bounds and chatter across the target until the step cap, so there is no trusted trajectory",
        "and nothing to differentiate. Up to δ1 = δ2 ≈ 100 half or more of the starts are masked, and a",
        "gradient would describe only the easy ones. From about 600 on every start converges and the",
        "loss is smooth (autodiff and finite differences agree to ~1e-9). The study therefore starts",
        "from δ1 = δ2 = 1000 and lets the optimiser move all six δ; the best gains are chosen by fewest",
        "masked held-out starts first, so the optimiser cannot drift back into the chattering region",
        "unnoticed.",
        "",
        "## 2. Tuning run",
        "",
        "| | initial | best (step " + str(b["step"]) + ") |",
        "|---|---:|---:|",
        f"| δ | {_gains(i)} | {_gains(b)} |",
        f"| training loss | {_f(i['train_loss'])} | {_f(b['train_loss'])} |",
        f"| held-out loss | {_f(i['heldout_loss'])} | {_f(b['heldout_loss'])} |",
        f"| held-out masked | {i['n_masked']} | {b['n_masked']} |",
        f"| held-out attracted (converged) | {i['attracted']}/{i['n_trusted']} | {b['attracted']}/{b['n_trusted']} |",
        f"| held-out median reach time to 5 cm (s) | {_f(i['reach_time_median'])} | {_f(b['reach_time_median'])} |",
        f"| held-out median RMS tilt (rad) | {_f(i['tilt_rms_median'])} | {_f(b['tilt_rms_median'])} |",
        f"| held-out max tilt (rad, set by the start attitude) | {_f(i['max_tilt_max'])} | {_f(b['max_tilt_max'])} |",
        "",
        f"Stopped: {result['stopped']} after {result['steps']} steps in {result['wall_time_s']:.0f} s.",
        "",
        "![loss](tune_run/loss.png) ![gains](tune_run/gains.png)",
        "",
        "![before/after](tune_run/before_after.png)",
        "",
    ]
    if pareto_rows:
        lines += [
            "## 3. Reach time vs tilt (loss-weight sweep)",
            "",
            "Each row is a separate tuning run from the same start with one weight changed (position",
            f"weight 1; at most {pareto_rows[0]['steps']} steps each).",
            "",
            "| tilt weight | margin weight | tuned δ | median reach time (s) | median RMS tilt (rad) "
            "| margin term | masked |",
            "|---:|---:|---|---:|---:|---:|---:|",
        ]
        for r in pareto_rows:
            lines.append(
                f"| {r['tilt_weight']:g} | {r['margin_weight']:g} | {', '.join(f'{v:.3g}' for v in r['delta'])} | "
                f"{_f(r['reach_time_median'])} | {_f(r['tilt_rms_median'])} | {_f(r['margin_term'])} "
                f"| {r['n_masked']} |"
            )
        lines += ["", "![pareto](tuning_pareto.png)", ""]
    lines += [
        "## From Table 1 itself",
        "",
        "With every loss term taken up to the first entry into r_τ (`[loss] to_entry = 1`), tuning can start",
        "from the paper's own gains: docs/studies/tuning_table1.md.",
        "",
    ]
    path.write_text("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--n", type=int, default=None, help="override train/held-out n")
    ap.add_argument("--steps", type=int, default=None, help="override optimizer.steps")
    ap.add_argument("--scan", type=int, default=9, help="number of δ1 = δ2 values in the scan")
    ap.add_argument("--n-check", type=int, default=4, help="starts in each gradient check (0: none)")
    ap.add_argument("--pareto", type=float, nargs="*", default=[0.0, 1.0, 10.0, 100.0], help="tilt weights")
    ap.add_argument(
        "--pareto-margin", type=float, nargs="*", default=[0.0, 0.1], help="margin weights (at the config's tilt)"
    )
    ap.add_argument("--pareto-steps", type=int, default=15)
    ap.add_argument("--doc", default=None, help="write the markdown report here (figures beside it)")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_tune_config(args.config)
    if args.n is not None:
        cfg["train"]["n"] = cfg["heldout"]["n"] = args.n
    if args.steps is not None:
        cfg["optimizer"]["steps"] = args.steps
    t0 = time.perf_counter()
    values = np.geomspace(float(TABLE1_DELTA[0]), 3000.0, args.scan)
    n_check = min(args.n_check, cfg["train"]["n"])
    scan_rows = scan(cfg, values, n_check)
    check = start_check(cfg, n_check) if n_check else None
    result = run_tune_config(cfg, out / "tune_run", progress=False)
    sets = [{"tilt": w} for w in args.pareto] + [{"margin": w} for w in args.pareto_margin]
    pareto_rows = pareto(cfg, sets, args.pareto_steps, out) if sets else []
    wall = time.perf_counter() - t0
    figures(scan_rows, pareto_rows, out)
    summary = {"scan": scan_rows, "tune": {k: result[k] for k in ("initial", "best", "final", "steps", "stopped")}}
    summary["pareto"] = pareto_rows
    summary["start_check"] = check
    summary["wall_time_s"] = wall
    (out / "study.json").write_text(json.dumps(summary, indent=1, default=float))
    if args.doc:
        doc = Path(args.doc)
        doc.parent.mkdir(parents=True, exist_ok=True)
        import shutil

        for f in ("tuning_scan.png", "tuning_pareto.png"):
            if (out / f).exists():
                shutil.copy(out / f, doc.parent / f)
        (doc.parent / "tune_run").mkdir(exist_ok=True)
        for f in ("loss.png", "gains.png", "before_after.png"):
            shutil.copy(out / "tune_run" / f, doc.parent / "tune_run" / f)
        write_doc(doc, cfg, scan_rows, check, result, pareto_rows, wall)
    return summary


if __name__ == "__main__":
    main()
