"""Docs that match the code: the README's API block runs, and the README names every label."""

import re
from pathlib import Path

import lbcs_jax as lb

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_api_block_runs(capsys):
    text = README.read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)
    assert ns["tr"].label == "converged"
    assert ns["ok"].tolist() == [False, False, True, True, True, True]
    assert ns["batch"].xs.shape == (2, lb.Settings().n_save, 12)
    assert capsys.readouterr().out.startswith("converged")


def test_readme_documents_every_outcome_and_the_test_command():
    text = README.read_text()
    for label in lb.OUTCOMES:
        assert f"| `{label}` |" in text
    ci = (README.parent / ".ci" / "run").read_text()
    cmd = "python -m pytest -q"
    assert cmd in text and cmd in ci


def test_readme_performance_table_is_the_last_benchmark_run():
    import json
    import sys

    sys.path.insert(0, str(README.parent / "benchmarks"))
    import throughput

    report = json.loads((README.parent / "benchmarks" / "last_run.json").read_text())
    assert throughput.markdown_table(report) in README.read_text(), (
        "README 'Performance' table differs from benchmarks/last_run.json: paste `python -c` output of "
        "throughput.markdown_table (printed at the end of every benchmark run)"
    )
