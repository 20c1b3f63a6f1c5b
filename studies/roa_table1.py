"""ROA study of the paper's Table 1 gains over position offsets from the target.

Two velocity cases (at rest; the paper's 0.5 m/s on every axis), and each of ξ, γ, δ scaled
by 0.1× and 10×. Every sweep uses the public sweep machinery (`lbcs_jax.sweep_config`),
so each row can be rerun alone with `lbcs sweep`.

    python studies/roa_table1.py --out out_roa --doc docs/studies/roa.md      # n = 32 per row
    python studies/roa_table1.py --out /tmp/r --n 2 --max-steps 300 --t1 1   # smoke size
    python studies/roa_table1.py --out out_roa --verify                       # each sample checked (≈ 3×)
    python studies/roa_table1.py --out out_roa --verify --rtol 1e-7               # as the Table 1 config

Each row answers the questions of `lbcs_jax.sweep.question_summary` (reaches, certified trapped,
settled, cannot settle; docs/certificates.md) next to the attracted fraction. `--doc` writes the
tables to DOC's `.table.md` sibling (pasted into the doc) and the Table 1 rows' figures beside it.
"""

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.params import make_params
from lbcs_jax.sweep_config import run_configs, validate_config

T1_XI = make_params().gains.xi
T1_GAMMA = make_params().gains.gamma
T1_DELTA = make_params().gains.delta


def study_configs(
    n: int,
    t1: float,
    max_steps: int,
    box: float,
    *,
    seed: int = 1,
    lateral: str = "full",
    verify: bool = False,
    rtol: float | None = None,
):
    """(name, config) for every row of the study; ``verify`` checks each sample by a second integration
    (docs/studies/roa.md, "Verification": unverified, the settled answers are one tolerance's); ``rtol``
    (atol = rtol/100) replaces the crossing solver's default 1e-8."""
    tol = {} if rtol is None else {"rtol": rtol, "atol": float(f"{rtol / 100:.12g}")}  # 1e-7 -> 1e-9 exactly
    rows = []
    for vel_name, vel in (("at rest", 0.0), ("0.5 m/s", 0.5)):
        for gain, base in (("none", None), ("xi", T1_XI), ("gamma", T1_GAMMA), ("delta", T1_DELTA)):
            for s in (1.0,) if gain == "none" else (0.1, 10.0):
                params = {} if base is None else {gain: [float(v) * s for v in np.asarray(base)]}
                cfg = {
                    "scenario": 1,
                    "t1": t1,
                    "n": n,
                    "seed": seed,
                    # lateral full: half the row a chunk (one per core of this 2-core machine), as
                    # many persistent lanes, the Table 1 config's measured best (benchmarks/roa_lanes.py);
                    # the mirror model runs a chunk in lockstep groups: one sample a chunk
                    "chunk_size": max(1, -(-n // 2)) if lateral == "full" else 1,
                    "lanes": max(1, -(-n // 2)),
                    "state": {"v": vel, "w": vel, "u": vel},
                    "sampler": {"kind": "uniform", "coords": ["x", "y", "z"], "low": [-box] * 3, "high": [box] * 3},
                    "params": params,
                    "settings": {"max_steps": max_steps, "lateral": lateral, **tol},
                    "verify": verify,
                }
                label = "Table 1" if gain == "none" else f"{gain} × {s:g}"
                rows.append((f"{label}, {vel_name}", validate_config(cfg)))
    return rows


QUESTIONS = ("reaches", "certified_trapped", "settled", "cannot_settle", "settled_if_mirror_law")
OTHER = ("left_domain", "lyapunov_increase", "nonfinite", "solver_failed")  # labels, besides unresolved
_NONE = {"n_yes": 0, "n_no": 0, "n_unresolved": 0, "fraction": None}  # a question a row does not have


def _q(a: dict) -> str:
    """'yes / no / unresolved; yes/(yes+no) [Wilson 95 %]; of all: lo–hi' for one question."""
    if a is _NONE:
        return "—"
    k, m, u = a["n_yes"], a["n_no"], a["n_unresolved"]
    n = k + m + u
    if a["fraction"] is None:
        return f"{k} / {m} / {u}; n/a"
    ci = f"[{a['ci_low']:.2f}, {a['ci_high']:.2f}]"
    return f"{k} / {m} / {u}; {a['fraction']:.2f} {ci}; of all: {k / n:.2f}–{(k + u) / n:.2f}"


def _frac(s: dict) -> str:
    if s["roa_fraction"] is None:
        return "n/a"
    return f"{s['roa_fraction']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"


def _frac_model(s: dict) -> str:
    """The attracted fraction with the mirror model's labels counted ('—' where nothing was modelled)."""
    return _frac(s["if_mirror_law"]) if "if_mirror_law" in s else "—"


def _rate(s: dict) -> str:
    r = s.get("samples_per_s")
    return "n/a (loaded)" if r is None else f"{r:.2f}"


def render(results, header: str) -> str:
    """The study's markdown tables from ``[(row name, summary)]``."""
    lines = [
        header,
        "| row | attracted / resolved (Wilson 95 %) | the same if the mirror law holds | converged | not_converged "
        "| max_steps | other unresolved | modelled | samples/s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in results:
        c = s["counts"]
        lines.append(
            f"| {name} | {_frac(s)} | {_frac_model(s)} | {c['converged']} | {c['not_converged']} | {c['max_steps']} | "
            f"{c['unresolved'] + sum(c[k] for k in OTHER)} | {s.get('n_modelled', 0)} | {_rate(s)} |"
        )
    lines += [
        "",
        "Questions (yes / no / unresolved; the fraction yes/(yes + no) with its Wilson 95 % interval; the range the "
        "fraction of all samples can take whatever the unresolved ones are):",
        "",
        "| row | reaches r_τ by t1 | certified trapped in r_τ by t1 | settled at t1 | cannot settle by t1 "
        "| settled at t1 if the mirror law holds |",
        "|---|---|---|---|---|---|",
    ]
    for name, s in results:
        q = s["questions"]
        lines.append(f"| {name} | " + " | ".join(_q(q.get(k, _NONE)) for k in QUESTIONS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--t1", type=float, default=60.0)
    ap.add_argument("--max-steps", type=int, default=5_000_000, help="per sample (default %(default)d)")
    ap.add_argument("--box", type=float, default=2.0, help="half-width of the offset box (m)")
    ap.add_argument(
        "--lateral",
        choices=("mirror", "full"),
        default="full",
        help="lateral motion in the target crossings (default %(default)s: integrated, half a row a chunk "
        "in persistent lanes; mirror: the mirror model, docs/numerics.md section 5, one sample a chunk, "
        "which no passage of these samples meets: the same answers, slower)",
    )
    ap.add_argument(
        "--verify",
        action="store_true",
        help="check every sample by a second integration at 10x tighter tolerances (about 3x the cost): "
        "where the two part the sample is unresolved (docs/studies/roa.md, Verification)",
    )
    ap.add_argument(
        "--rtol",
        type=float,
        default=None,
        help="the crossing solver's rtol, atol = rtol/100 (default: its own, 1e-8; the Table 1 config "
        "uses 1e-7: docs/studies/roa.md, Tolerances)",
    )
    ap.add_argument("--doc", default=None, help="write the markdown tables to DOC's .table.md sibling")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    out = Path(args.out)
    results = []
    t0 = time.perf_counter()
    rows = study_configs(
        args.n, args.t1, args.max_steps, args.box, lateral=args.lateral, verify=args.verify, rtol=args.rtol
    )
    # each row's files are written while the next row sweeps (run_configs): its line prints after that
    summaries = run_configs(((cfg, out / f"row{i:02d}") for i, (_, cfg) in enumerate(rows)), progress=False)
    for (name, _), s in zip(rows, summaries, strict=True):
        results.append((name, s))
        c = s["counts"]
        print(
            f"{name:24s} attracted/resolved {_frac(s):20s} if the law holds {_frac_model(s):20s} converged "
            f"{c['converged']:3d} not_conv {c['not_converged']:3d} max_steps {c['max_steps']:3d} other "
            f"{c['unresolved'] + sum(c[k] for k in OTHER):3d}  "
            f"modelled {s.get('n_modelled', 0):3d}  {_rate(s)}/s; "
            + "; ".join(f"{k} {_q(s['questions'].get(k, _NONE))}" for k in QUESTIONS),
            flush=True,
        )
    wall = time.perf_counter() - t0
    (out / "study.json").write_text(json.dumps({n: s for n, s in results}, indent=2, default=float))
    if args.doc:
        doc = Path(args.doc)
        doc.parent.mkdir(parents=True, exist_ok=True)
        header = (
            f"<!-- generated by: python studies/roa_table1.py --out {args.out} --n {args.n} --t1 {args.t1:g} "
            f"--max-steps {args.max_steps} --box {args.box:g} --lateral {args.lateral}"
            + (" --verify" if args.verify else "")
            + (f" --rtol {args.rtol:g}" if args.rtol is not None else "")
            + f" --doc {args.doc}; "
            f"total wall {wall:.0f} s -->"
        )
        doc.with_suffix(".table.md").write_text(render(results, header))  # pasted into the doc
        for fig, name in (("outcome_map", "outcomes"), ("questions_map", "questions_map")):  # Table 1, at rest
            src = out / "row00" / f"{fig}.png"
            if src.exists():
                shutil.copyfile(src, doc.parent / f"roa_table1_{name}.png")
    return results


if __name__ == "__main__":
    main()
