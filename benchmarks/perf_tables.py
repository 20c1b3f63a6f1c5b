"""The tables of docs/performance.md, generated from the committed benchmark JSON files.

Usage: ``python benchmarks/perf_tables.py`` prints every table in the order of the page, each under
the name of the file it comes from; paste them into docs/performance.md after a benchmark run. The
first two are ``throughput.markdown_table`` and ``throughput.numba_table`` of ``last_run.json``
(tests/test_docs.py checks that the first one is on the page); the last is
``sampled_throughput.markdown_table`` of ``sampled_throughput.json``.
"""

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

SOLVER_NAMES = {
    "tsit5": "Tsit5",
    "dopri8": "Dopri8",
    "kvaerno5": "Kvaerno5 (PI, Newton 1e-5/1e-7)",
    "sundman_dp5": "sundman_dp5",
}


def load(name: str) -> dict:
    return json.loads((HERE / name).read_text())


def quick_table(report: dict) -> str:
    """Every solver side by side: traj/s at the largest batch (error of the final states, m)."""
    solvers = list(next(iter(report["workloads"].values()))["jax"])
    batch = str(max(report["settings"]["batch_sizes"]))
    lines = [
        "| workload | " + " | ".join(SOLVER_NAMES.get(s, s) for s in solvers) + " |",
        "|---|" + "---|" * len(solvers),
    ]
    for wl, row in report["workloads"].items():
        rates = {s: v["by_batch"][batch]["traj_per_s"] for s, v in row["jax"].items()}
        best = max(rates, key=rates.get)
        cells = []
        for s in solvers:
            v = row["jax"][s]
            rate = f"{rates[s]:.1f}"
            cells.append(f"{f'**{rate}**' if s == best else rate} ({v['max_err_vs_reference']:.1e})")
        lines.append(f"| {wl} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def lane_step_table(report: dict) -> str:
    lines = [
        "| solver | diffrax step traj/s | unrolled traj/s | speedup | steps/traj (diffrax / unrolled) "
        "| labels agree | max end-state difference |",
        "|---|---|---|---|---|---|---|",
    ]
    for s, v in report["solvers"].items():
        a, b = v["steps_per_traj"]
        lines.append(
            f"| {SOLVER_NAMES.get(s, s)} | {v['diffrax_step_traj_per_s']:.1f} | {v['unrolled_traj_per_s']:.1f} "
            f"| {v['speedup']:.2f}× | {a:.0f} / {b:.0f} | {'yes' if v['labels_agree'] else 'no'} "
            f"| {v['max_abs_x_end_diff']:.1e} |"
        )
    return "\n".join(lines)


def rhs_layouts_table(report: dict) -> str:
    cols = ["lanes", "shared_params", "transposed", "soa", "soa_boundaries"]
    heads = ["`lanes` (the tool)", "shared params", "(12, lanes)", "struct of arrays", "struct of arrays + boundaries"]
    lines = ["| lanes | " + " | ".join(heads) + " |", "|---|" + "---|" * len(cols)]
    for w in report["widths"]:
        row = report["ns_per_lane"][str(w)]
        lines.append(f"| {w} | " + " | ".join(f"{row[c]:.0f}" for c in cols) + " |")
    el = ", ".join(f"{k} {v:.2f}" for k, v in report["element_ns"].items())
    lines.append("")
    lines.append(
        f"XLA's cost per float64 element (ns): {el}; the arithmetic floor of the field at these costs "
        f"{report['arithmetic_floor_ns']:.0f} ns; numba's field {report['numba_rhs_ns']:.0f} ns."
    )
    return "\n".join(lines)


def roa_lanes_table(report: dict) -> str:
    lines = [
        "| variant | wall s | samples/s | speedup | steps | same answers |",
        "|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['variant']} | {r['wall_s']:.1f} | {r['samples_per_s']:.3f} | {r['speedup']:.2f}× "
            f"| {r['steps']} | {'yes' if r['same_answers'] else 'no'} |"
        )
    return "\n".join(lines)


def roa_study_vs_rev_table(report: dict) -> str:
    old = report["rev"][:7]
    return "\n".join(
        [
            f"| run | baseline {old} | this checkout, empty cache | rerun, cache filled "
            "| same starts | same answers on the rerun |",
            "|---|---|---|---|---|---|",
            f"| wall s | {report['old_wall_s']:.1f} | {report['new_wall_s']:.1f} (**{report['speedup']:.1f}×**) "
            f"| {report['new_warm_wall_s']:.1f} (**{report['speedup_warm']:.1f}×**) "
            f"| {'yes' if report['same_starts'] else 'no'} | {'yes' if report['warm_same_answers'] else 'no'} |",
        ]
    )


def main() -> None:
    import sampled_throughput
    import throughput

    last = load("last_run.json")
    tables = [
        ("last_run.json: throughput.markdown_table", throughput.markdown_table(last)),
        ("last_run.json: throughput.numba_table", throughput.numba_table(last)),
        ("quick_run.json", quick_table(load("quick_run.json"))),
        ("lane_step.json", lane_step_table(load("lane_step.json"))),
        ("rhs_layouts.json", rhs_layouts_table(load("rhs_layouts.json"))),
        ("roa_lanes.json", roa_lanes_table(load("roa_lanes.json"))),
        ("roa_study_vs_rev.json", roa_study_vs_rev_table(load("roa_study_vs_rev.json"))),
        ("sampled_throughput.json", sampled_throughput.markdown_table(load("sampled_throughput.json"))),
    ]
    for name, text in tables:
        print(f"<!-- {name} -->\n{text}\n")


if __name__ == "__main__":
    main()
