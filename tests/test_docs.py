"""Docs that match the code: the README's API block runs, the README and the user guide name every
label, the performance page shows the last benchmark run, the front page stays short, and every
relative link in the README, CHANGELOG.md and docs/ points to a file that exists."""

import json
import re
from pathlib import Path

import pytest

import lbcs_jax as lb

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
GUIDE = ROOT / "docs" / "guide.md"
PERFORMANCE = ROOT / "docs" / "performance.md"
README_MAX_LINES = 180
LINKED_DOCS = [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_readme_api_block_runs(capsys):
    text = README.read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)
    assert ns["tr"].label == "converged"
    assert ns["ok"].tolist() == [False, False, True, True, True, True]
    assert ns["batch"].xs.shape == (2, lb.Settings().n_save, 12)
    assert capsys.readouterr().out.startswith("converged")


def test_readme_documents_every_outcome():
    text = README.read_text()
    for label in lb.OUTCOMES:
        assert f"| `{label}` |" in text


def readme_commands(text: str) -> tuple[str, list[str]]:
    """The README's install command (the first line of its first bash block) and its one-line test commands."""
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    install = blocks[0].splitlines()[0]
    tests = [b.strip() for b in blocks if b.strip().startswith("python -m pytest") and "\n" not in b.strip()]
    return install, tests


def ci_disagreements(readme: str, ci: str) -> list[str]:
    """Where .ci/run does not run the README's install line and full-suite command as written."""
    install, tests = readme_commands(readme)
    lines = [line.strip() for line in ci.splitlines() if line.strip() and not line.strip().startswith("#")]
    found = []
    if install not in lines:
        found.append(f"the README's install line {install!r} is not a line of .ci/run")
    full = tests[-1]
    at = [i for i, line in enumerate(lines) if line == full or line.endswith(f" {full}")]
    if not at:
        found.append(f"the README's test command {full!r} is not a line of .ci/run")
    elif any("pip install" in line and line != install for line in lines[: at[0]]):
        found.append("an install beyond the README's comes before its test command")
    return found


def test_ci_runs_the_readmes_install_and_test_commands_as_written():
    """A newcomer's two commands are CI's: .ci/run holds the README's install line and full-suite command
    verbatim (planted: another extra in CI's install, the bench extra installed first, no test command)."""
    readme, ci = README.read_text(), (ROOT / ".ci" / "run").read_text()
    install, tests = readme_commands(readme)
    assert install == "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]'"
    assert tests == ["python -m pytest -q -m quick", "python -m pytest -q -n 2 --dist loadfile"]
    assert ci_disagreements(readme, ci) == []
    assert ci_disagreements(readme, ci.replace("'.[test]'", "'.[test,bench]'"))
    assert ci_disagreements(readme, f"pip install -e '.[bench]'\n{ci}")
    assert ci_disagreements(readme, ci.replace(tests[-1], "python -m pytest -q -m quick"))


def test_guide_defines_every_outcome():
    text = GUIDE.read_text()
    for label in lb.OUTCOMES:
        assert f"| `{label}` |" in text, f"docs/guide.md's outcome table lacks {label!r}"


def test_performance_table_is_the_last_benchmark_run():
    import json
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import throughput

    report = json.loads((ROOT / "benchmarks" / "last_run.json").read_text())
    assert throughput.markdown_table(report) in PERFORMANCE.read_text(), (
        "docs/performance.md's table differs from benchmarks/last_run.json: paste `python -c` output of "
        "throughput.markdown_table (printed at the end of every benchmark run)"
    )


def test_readme_is_a_short_front_page():
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail into docs/"


# [text](target) and ![alt](target); the target ends at whitespace or ')' (an optional "title" is skipped).
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)


def relative_links(text: str) -> list[str]:
    """The relative link targets of a markdown text, outside code blocks and inline code, without anchors."""
    text = _FENCE.sub("", text)
    text = re.sub(r"`[^`\n]*`", "", text)
    out = []
    for target in _LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
            continue  # http(s):, mailto:, ... and links within the same page
        out.append(target.split("#", 1)[0])
    return out


def test_relative_links_finds_what_it_should():
    text = (
        "[a](docs/a.md#x) ![b](figures/b.png) [c](https://x.org/y) [d](#top) `[e](no.md)`\n"
        '[f](../g.md "title")\n```\n[h](in_code.md)\n```\n'
    )
    assert relative_links(text) == ["docs/a.md", "figures/b.png", "../g.md"]


@pytest.mark.parametrize("doc", LINKED_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc):
    missing = [t for t in relative_links(doc.read_text()) if not (doc.parent / t).exists()]
    assert not missing, f"{doc.relative_to(ROOT)} links to missing files: {missing}"


def test_the_top_level_holds_the_entry_points_and_paper_the_equations():
    # issue 17: a short top level; every function of lb.paper cites the paper (an equation or section).
    assert len(lb.__all__) <= 21  # 21: tune_robust (issue 36, item 6), beside tune
    assert all(hasattr(lb, name) for name in lb.__all__)
    for name in lb.paper.__all__:
        obj = getattr(lb.paper, name)
        if callable(obj) and not isinstance(obj, type):
            doc = obj.__doc__ or ""
            if name == "lyapunov_grad":  # jax.grad's wrapper: the module docstring names eq. (20)
                continue
            assert re.search(r"\beqs?\. \(|section IV", doc), f"lb.paper.{name} does not cite the paper"
    assert "lyapunov_grad" in lb.paper.__doc__ and "eq. (20)" in lb.paper.__doc__


def test_docs_and_the_notebook_name_only_what_the_top_level_holds():
    # Every `lb.X` in the README, docs/ and the notebook (prose and code) is an entry point, and
    # every `lb.paper.X` is one of the paper's names: renamed or moved names are caught here.
    texts = {p: p.read_text() for p in [ROOT / "README.md", ROOT / "notebooks" / "README.md", *DOCS.rglob("*.md")]}
    nb = json.loads((ROOT / "notebooks" / "gain_tradeoffs.ipynb").read_text())
    texts["gain_tradeoffs.ipynb"] = "\n".join("".join(c["source"]) for c in nb["cells"])
    for path, text in texts.items():
        for m in re.finditer(r"\blb\.([A-Za-z_]\w*)(?:\.([A-Za-z_]\w*))?", text):
            name, sub = m.groups()
            assert name in lb.__all__ or name == "__version__", f"{path}: lb.{name} is not in lbcs_jax.__all__"
            if name == "paper" and sub is not None:
                assert sub in lb.paper.__all__, f"{path}: lb.paper.{sub} is not in lbcs_jax.paper.__all__"


def test_every_quick_tier_name_is_a_test_of_its_file():
    """The quick tier (tests/conftest.py's QUICK) names only tests that exist: a renamed or deleted test
    would otherwise leave the tier silently smaller."""
    from conftest import QUICK

    for name, tests in QUICK.items():
        path = ROOT / "tests" / name
        assert path.is_file(), f"QUICK names {name}, which is not a test file"
        defined = set(re.findall(r"^def (test\w*)\(", path.read_text(), re.M))
        assert not set(tests or ()) - defined, f"{name}: {sorted(set(tests or ()) - defined)} are not its tests"


def test_the_guides_layout_names_every_module_of_the_package():
    """Catches a module added, renamed or split without the guide's "Layout and dependencies" list saying so
    (the list is how a reader finds where a concern lives), or a module listed that no longer exists."""
    guide = (ROOT / "docs" / "guide.md").read_text()
    section = guide.split("## Layout and dependencies", 1)[1].split("Then `tests/`", 1)[0]
    listed = set(re.findall(r"`([a-z_]+\.py)`", section))
    modules = {p.name for p in (ROOT / "lbcs_jax").glob("*.py")} - {"__init__.py"}
    assert listed == modules, f"missing: {sorted(modules - listed)}; gone: {sorted(listed - modules)}"
