"""Hygiene: short reprs of the result types, ``lbcs --version``, and what stands in for diffrax's
private names (the root finder's tolerance marker, the vendored ``WrapTerm``)."""

import os
import subprocess
import sys

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax import cli
from lbcs_jax.lanes import FIRST_STEP
from lbcs_jax.simulate import SOLVERS, make_solver
from lbcs_jax.tune import TuneResult

FAST = lb.Settings(solver="tsit5", n_save=11)


@pytest.fixture(scope="module")
def sc():
    return lb.scenario(1)


def test_trajectory_repr_is_short(sc):
    tr = lb.simulate(sc.x0, sc.params, 1.0, settings=FAST)
    r = repr(tr)
    assert len(r) < 200, r
    assert r.startswith(f"Trajectory({tr.label}, t_end=1 s, {int(tr.num_steps)} steps") and "xs (11, 12)" in r


def test_batched_trajectory_repr_counts_labels(sc):
    x0s = jnp.stack([sc.x0] * 3)
    batch = jax.vmap(lb.simulate_batchable, (0, None, None, None, None))(x0s, sc.params, 0.0, 1.0, FAST)
    r = repr(batch)
    assert len(r) < 200, r
    label = batch.label[0]
    assert r == f"Trajectory(batch of 3: 3 {label}; xs (3, 11, 12))"


def test_trajectory_repr_survives_placeholder_fields(sc):
    # Under jit or tree_map the fields are tracers or arbitrary objects: still a short repr.
    tr = lb.simulate(sc.x0, sc.params, 1.0, settings=FAST)
    assert repr(jax.tree_util.tree_map(lambda _: None, tr)) == "Trajectory(xs ())"
    seen = []
    jax.jit(lambda t: seen.append(repr(t)) or t.t_end)(tr)
    assert seen == ["Trajectory(xs (11, 12))"]


def test_tune_result_repr_is_short(sc):
    p = sc.params
    row = {"step": 1, "val": {"loss": 0.125, "n_masked": 0}}
    history = [{"step": 0, "val": {"loss": 0.5, "n_masked": 1}}, row] + [
        {"step": k, "val": {"loss": 1.0, "n_masked": 0}} for k in range(2, 40)
    ]
    res = TuneResult(p, p, p, 1, history, "early_stopping", 12.34, ("xi", "delta"))
    r = repr(res)
    assert len(r) < 200, r
    assert r == (
        "TuneResult(early_stopping after 40 evaluated steps, best step 1: val loss 0.125 (0 masked); "
        "groups xi, delta; 12.3 s)"
    )
    res = res._replace(history=[{"step": 1, "val": {"loss": None, "n_masked": 3}}])
    assert "val loss n/a (3 masked)" in repr(res)


def test_cli_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.strip() == f"lbcs_jax {lb.__version__}"


def test_no_private_diffrax_imports():
    from pathlib import Path

    src = Path(lb.__file__).parent
    bad = [f.name for f in src.glob("*.py") if "diffrax._" in f.read_text()]
    assert bad == []


@pytest.mark.parametrize("name", ["kvaerno3", "kvaerno5"])
def test_make_solver_never_leaves_diffrax_tolerance_marker(name):
    # diffrax's default root finder carries a marker ("take the controller's tolerances") that only
    # diffeqsolve resolves; the lanes call the step API, so make_solver must always give numbers.
    marker = diffrax.with_stepsize_controller_tols(diffrax.VeryChord)().rtol
    assert SOLVERS[name]().root_finder.rtol is marker
    s = lb.Settings(solver=name, rtol=1e-7, atol=1e-9)
    rf = make_solver(s).root_finder
    assert (rf.rtol, rf.atol) == (1e-5, 1e-7) and marker not in (rf.rtol, rf.atol, rf.norm)
    rf = make_solver(s._replace(newton_rtol=1e-6, newton_atol=1e-8)).root_finder
    assert (rf.rtol, rf.atol) == (1e-6, 1e-8)


def test_a_bare_term_with_the_first_step_is_what_diffeqsolve_steps():
    """The lane engine steps a bare ``ODETerm`` and starts its controller at :data:`~lbcs_jax.lanes.FIRST_STEP`;
    ``diffeqsolve`` wraps the term for the direction of time and lets the controller pick the first step.
    Both must give the same values bitwise (planted: a first step of the heuristic, or another
    FIRST_STEP, differs in the controller's first value)."""
    # diffrax's own wrapper, imported here only to pin the premise (lbcs_jax does not use it).
    private = pytest.importorskip("diffrax._term")
    f = lambda t, y, args: -y * (1.0 + t) + args
    y = jnp.linspace(-1.0, 2.0, 12)
    ctrl = diffrax.PIDController(rtol=1e-8, atol=1e-10).wrap(1)
    outs = []
    for term, dt0 in ((diffrax.ODETerm(f), FIRST_STEP), (private.WrapTerm(diffrax.ODETerm(f), jnp.asarray(1)), None)):
        c = term.contr(0.25, 0.5)
        solver = diffrax.Tsit5()
        ss = solver.init(term, 0.0, 0.01, y, 0.5)
        step = solver.step(term, 0.0, 0.01, y, 0.5, ss, False)
        outs.append(
            [
                term.vf(0.3, y, 0.5),
                c,
                term.prod(term.vf(0.3, y, 0.5), c),
                term.vf_prod(0.3, y, 0.5, c),
                ctrl.init(term, 0.0, 1.0, y, dt0, 0.5, solver.func, 5)[0],
                step[0],
                step[1],
            ]
        )
        assert not term.is_vf_expensive(0.0, 1.0, y, 0.5)
    for a, b in zip(*outs, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    bare = ctrl.init(diffrax.ODETerm(f), 0.0, 1.0, y, None, 0.5, diffrax.Tsit5().func, 5)[0]
    assert float(bare) != FIRST_STEP  # the heuristic's step: the bare term alone would not match
    assert float(outs[0][4]) == 0.01


def test_cli_compile_cache_is_used_and_gives_the_same_numbers(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    env = {**os.environ, "LBCS_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "lbcs_jax.cli", "simulate", "--scenario", "1", "--t1", "0.5", "--n-save", "11"]
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        subprocess.run([*cmd, "--out", str(out)], env=env, check=True, capture_output=True)
        runs.append(np.load(out / "trajectory.npz"))
        if k == 0:
            entries = sorted(p.name for p in cache.iterdir())
            assert entries, "the first run wrote nothing to the compilation cache"
    assert sorted(p.name for p in cache.iterdir()) == entries  # the second run compiled nothing new
    for name in ("ts", "xs", "L", "outcome"):
        np.testing.assert_array_equal(runs[0][name], runs[1][name])
    monkeypatch.setenv("LBCS_CACHE_DIR", "off")
    assert cli.compile_cache_dir() is None
    monkeypatch.setenv("LBCS_CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cli.compile_cache_dir() == tmp_path / "xdg" / "lbcs_jax" / "jax"


def test_plots_show_the_result(sc):
    tr = lb.simulate(sc.x0, sc.params, 1.0, settings=FAST)
    fig = tr.plot(sc.params, title="s1")
    assert fig.get_suptitle() == f"s1  outcome: {tr.label}"
    with pytest.raises(ValueError, match="one trajectory"):
        jax.vmap(lambda x: lb.simulate_batchable(x, sc.params, 0.0, 1.0, FAST))(jnp.stack([sc.x0] * 2)).plot(sc.params)
    res = lb.sweep(np.stack([np.asarray(sc.x0)] * 3), sc.params, 0.2, settings=FAST, progress=False)
    bars = res.plot().axes[0].patches  # one bar per label, its width the count
    assert [int(b.get_width()) for b in bars] == [int(np.sum(res.outcome == i)) for i in range(len(lb.OUTCOMES))]
