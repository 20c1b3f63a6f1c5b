"""The ROA study (`studies/roa_table1.py`) at an older commit against this checkout, one after the
other on the same machine, with the same command line.

    python benchmarks/roa_study_vs_rev.py [--rev 124b3fd] [--json OUT] [--new-lateral full|mirror]
        [-- --n 32 --t1 60 --max-steps 20000 --box 2]

Issue 18's goal reads "the Table 1 ROA study ≥ 10× faster than its last committed 804 s with answers
at least as informative"; those 804 s are the run at commit 124b3fd of exactly the default study
arguments here. The script checks the revision out into a temporary git worktree, runs its study
there (its own package on PYTHONPATH), then this checkout's twice, each in a fresh process: first with
an empty compilation cache (each side compiles what it needs), then again with the cache the first run
filled (a rerun, as a user's second run of the study). It reports the wall times and each row's answers: the
outcome counts and attracted fraction every version reports, and the questions (reaches, certified
trapped, settled, cannot settle) where the version has them (from commit b8f1d28 on), whether both
drew the same starts, and which commit this checkout is (and whether it has uncommitted changes).
``--new-lateral`` (default full) is passed to this checkout's study (older versions have no such
option). Not a timed test: a benchmark to run by hand (≈ 6.5 min at the defaults on 2 cores).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STUDY_ARGS = ["--n", "32", "--t1", "60", "--max-steps", "20000", "--box", "2"]
MAIN = ("converged", "not_converged", "max_steps")  # the table's first three counts; others named


def _run_study(tree: Path, out: Path, args: list[str], cache: Path) -> float:
    """Wall time (s) of ``python studies/roa_table1.py --out OUT ARGS`` in ``tree``, its package first,
    with the compilation cache folder ``cache`` (versions before this script's have none for studies)."""
    path = os.pathsep.join(p for p in (str(tree), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=path, LBCS_CACHE_DIR=str(cache))
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "studies/roa_table1.py", "--out", str(out), *args],
        cwd=tree,
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def _rows(out: Path) -> dict:
    """{row name: answers} from a study's study.json: counts, attracted fraction, questions if any."""
    study = json.loads((out / "study.json").read_text())
    rows = {}
    for name, s in study.items():
        q = s.get("questions", {})
        rows[name] = {
            "counts": s["counts"],
            "attracted": s.get("roa_fraction"),
            "questions": {k: [v["n_yes"], v["n_no"], v["n_unresolved"]] for k, v in q.items() if isinstance(v, dict)},
        }
    return rows


def _same_starts(old: Path, new: Path) -> bool:
    """Whether every row drew the same initial states in both runs."""
    rows = sorted(p.name for p in new.glob("row*"))
    old_rows = sorted(p.name for p in old.glob("row*"))
    if rows != old_rows:
        return False
    return all(
        np.array_equal(np.load(old / r / "samples.npz")["x0s"], np.load(new / r / "samples.npz")["x0s"]) for r in rows
    )


def _git(*args: str, cwd: Path = ROOT) -> str:
    """``git -C cwd ARGS``'s output, stripped (raises if git fails)."""
    return subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True, check=True).stdout.strip()


def _checkout() -> tuple[str, bool, str]:
    """This checkout's commit, whether its tracked files differ from it, and that difference."""
    diff = _git("diff", "HEAD")
    return _git("rev-parse", "HEAD"), bool(diff), diff


def compare(rev: str, study_args: list[str], *, new_lateral: str | None = None, work: Path) -> dict:
    """Run the study at ``rev`` (a git worktree under ``work``) and in this checkout; the report.

    Raises:
        RuntimeError: this checkout changed while the study ran (the report would name the wrong code).
    """
    before = _checkout()
    tree = work / "tree"
    _git("worktree", "add", "--detach", "-q", str(tree), rev)
    try:
        sha = _git("rev-parse", "HEAD", cwd=tree)
        old_s = _run_study(tree, work / "old", study_args, work / "cache_old")
    finally:
        gone = subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], check=False)
        if gone.returncode:
            print(f"warning: could not remove the worktree {tree}", file=sys.stderr)
    new_args = study_args + (["--lateral", new_lateral] if new_lateral else [])
    new_s = _run_study(ROOT, work / "new", new_args, work / "cache")  # a cold cache
    warm_s = _run_study(ROOT, work / "warm", new_args, work / "cache")  # the rerun: compiled already
    if _checkout() != before:
        raise RuntimeError("this checkout changed while the studies ran: run the benchmark again")
    return {
        "rev": sha,
        "new_rev": before[0],
        "new_dirty": before[1],
        "study_args": study_args,
        "new_args": new_args,
        "old_wall_s": old_s,
        "new_wall_s": new_s,
        "speedup": old_s / new_s,
        "new_warm_wall_s": warm_s,
        "speedup_warm": old_s / warm_s,
        "warm_same_answers": _rows(work / "warm") == _rows(work / "new"),
        "same_starts": _same_starts(work / "old", work / "new"),
        "old": _rows(work / "old"),
        "new": _rows(work / "new"),
    }


def _cell(r: dict) -> str:
    c = dict(r["counts"])
    main = "/".join(str(c.pop(k, 0)) for k in MAIN)
    other = "".join(f" + {k} {v}" for k, v in c.items() if v)
    frac = "n/a" if r["attracted"] is None else f"{r['attracted']:.2f}"
    q = "; ".join(f"{k} {'/'.join(map(str, v))}" for k, v in r["questions"].items()) or "no questions"
    return f"{main}{other}, attracted {frac}; {q}"


def markdown_table(report: dict) -> str:
    """Per row: both versions' answers (converged/not_converged/max_steps, + any other label's count,
    attracted, questions yes/no/unresolved)."""
    lines = [
        f"Walls: {report['rev'][:7]} {report['old_wall_s']:.1f} s, this checkout {report['new_wall_s']:.1f} s "
        f"({report['speedup']:.1f}x), rerun with its compilation cache {report['new_warm_wall_s']:.1f} s "
        f"({report['speedup_warm']:.1f}x, the same answers: {report['warm_same_answers']}); "
        f"same starts: {report['same_starts']}",
        "",
        f"| row | {report['rev'][:7]} | this checkout |",
        "|---|---|---|",
    ]
    for name, new in report["new"].items():
        old = report["old"].get(name)
        lines.append(f"| {name} | {_cell(old) if old else '—'} | {_cell(new)} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else None
    mine = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", default="124b3fd", help="the older commit (default: the 804 s run's)")
    ap.add_argument("--new-lateral", choices=("mirror", "full"), default="full")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(mine)
    with tempfile.TemporaryDirectory() as d:
        report = compare(args.rev, extra or STUDY_ARGS, new_lateral=args.new_lateral, work=Path(d))
    print(markdown_table(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
