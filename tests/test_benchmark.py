"""The throughput benchmark at tiny size: every field present, both sides agree, ratio finite."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import numba_baseline  # noqa: E402
import throughput  # noqa: E402

# `numba` marks the tests that use numba (the bench extra); CI runs them again after installing it (.ci/run).
needs_numba = pytest.mark.skipif(numba_baseline.numba is None, reason="numba not installed (the bench extra)")


def test_numpy_baseline_is_the_closed_loop():
    import numpy as np
    from conftest import random_states

    import lbcs_jax as lb
    from lbcs_jax.formulation import FORMULATIONS

    for n in (1, 2):
        p = lb.scenario(n).params
        f = throughput.numpy_closed_loop(p)
        for x in random_states(p, 10, seed=70 + n, tilt=0.5):
            np.testing.assert_allclose(f(0.0, x), np.asarray(lb.paper.closed_loop(x, p)), rtol=1e-9, atol=1e-12)
        fb = throughput.numpy_barrier_closed_loop(p)
        vf = FORMULATIONS["barrier"].vector_field
        for x in random_states(p, 10, seed=80 + n, tilt=0.5):
            y = throughput.to_barrier_np(np.asarray(x), p)
            np.testing.assert_allclose(throughput.from_barrier_np(y, p), x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(fb(0.0, y), np.asarray(vf(y, p)), rtol=1e-9, atol=1e-12)


def test_throughput_smoke(tmp_path):
    """The whole benchmark at n = 2: every field present, lbcs_jax agrees with scipy and with the reference.
    (Its numba rows, where numba is installed; CI's numba step runs them alone:
    test_numba_rows_reach_the_tools_accuracy.)"""
    out = tmp_path / "b.json"
    throughput.main(["--n", "2", "--scipy-n", "2", "--batch-sizes", "1", "2", "--solver", "tsit5", "--json", str(out)])
    d = json.loads(out.read_text())
    assert d["flops_per_rhs"] > 0 and d["rhs_ns_per_lane"] > 0
    assert d["machine"]["numpy_matmul_flops"] > 0 and d["peak_rss_MiB"] > 0
    for wl in ("benign", "stiff"):
        row = d["workloads"][wl]
        assert set(row["scipy"]) == {"LSODA", "Radau", "DOP853"} and row["scipy_best"] in row["scipy"]
        assert all(v["all_ok"] for v in row["scipy"].values())  # barrier coordinates: every method succeeds
        j = row["jax"]["tsit5"]
        assert j["agree"] and j["max_abs_final_state_diff_vs_scipy"] < 1e-5
        # accuracy is measured against an independent tight reference, for both sides
        assert 0 <= j["max_err_vs_reference"] < 1e-5 and 0 <= row["scipy_max_err_vs_reference"] < 1e-5
        assert math.isfinite(j["ratio_vs_scipy_best"]) and j["ratio_vs_scipy_best"] > 0
        # Ratios of two timings: reported, not asserted beyond being positive (no timing assertions in
        # tests; on a loaded machine either side can be slowed — one CI run failed here).
        assert 0 < j["fraction_of_limit"] and math.isfinite(j["fraction_of_limit"])
        assert (
            j["rhs_only_traj_per_s"] > 0 and 0 < j["fraction_of_rhs_only"] and math.isfinite(j["fraction_of_rhs_only"])
        )
        assert j["lockstep_traj_per_s"] > 0 and j["lockstep_chunk"] == 2
        for b in ("1", "2"):
            q = j["by_batch"][b]
            assert q["traj_per_s"] > 0 and q["steps_per_traj"] > 0 and q["compile_s"] > 0 and q["n"] == 2
        if numba_baseline.numba is not None:
            nb = row["numba"]
            assert nb["prange"]["traj_per_s"] > 0 and nb["serial"]["traj_per_s"] > 0 and nb["rhs_ns"] > 0
            # a start may fail at the crossing by rounding luck (see test_numba_dop853_is_scipys_dop853)
            assert nb["prange"]["n_failed"] <= 1 and nb["max_err_vs_reference"] < 1e-5
            assert math.isfinite(nb["ratio_at_equal_accuracy"]["tsit5"])
    if numba_baseline.numba is not None:
        assert "numba prange / serial traj/s" in throughput.numba_table(d)


@pytest.mark.numba
def test_numba_rows_reach_the_tools_accuracy():
    """The numba baseline's rows on two benign starts, against an independent reference (scipy's DOP853 at
    1000× tighter tolerances): catches a numba run that fails, is less accurate than the lbcs_jax row it is
    compared with at the tolerance it reports, or a ratio or table that is not computed."""
    pytest.importorskip("numba")
    params, x0s, t1 = throughput.workload("benign", 2)
    args = throughput.parse_args(["--n", "2"])
    ref_x, _, _ = throughput.run_scipy(params, x0s, t1, args.rtol / 1000, args.atol / 1000, "DOP853")
    target = 1e-6  # what an lbcs_jax row of the benchmark reaches on this workload
    jax_row = {"max_err_vs_reference": target, "by_batch": {"1": {"traj_per_s": 10.0}}, "best_batch": "1"}
    row = {"jax": {"tsit5": jax_row}}
    nb = throughput.numba_rows(params, x0s, t1, args, ref_x, 2, row)
    assert nb["prange"]["n_failed"] == 0 and nb["serial"]["n_failed"] == 0
    assert nb["reached"] and nb["max_err_vs_reference"] <= target and nb["target_err"] == target
    assert nb["prange"]["traj_per_s"] > 0 and nb["serial"]["traj_per_s"] > 0 and nb["rhs_ns"] > 0
    assert math.isfinite(nb["ratio_at_equal_accuracy"]["tsit5"]) and nb["ratio_at_equal_accuracy"]["tsit5"] > 0
    table = throughput.numba_table({"workloads": {"benign": {**row, "numba": nb}}})
    assert "numba prange / serial traj/s" in table and "| benign |" in table


def test_quick_sets_the_small_run():
    a = throughput.parse_args(["--quick", "--n", "5000"])
    assert (a.n, a.scipy_n, a.batch_sizes) == (200, 5, [1, 10, 100])
    a = throughput.parse_args([])
    assert (a.n, a.scipy_n, a.batch_sizes) == (1000, 20, [1, 10, 100, 500, 1000])


def test_evals_per_step_counts_the_explicit_stages():
    # One unrolled step of each explicit solver evaluates the RHS this often (FSAL: the first
    # stage comes from the previous step).
    import jax.numpy as jnp

    from lbcs_jax.lanes import unrolled_erk_step
    from lbcs_jax.simulate import SOLVERS

    for name in ("tsit5", "dopri8"):
        calls = []

        def vf(t, y, args, calls=calls):
            calls.append(t)
            return -y

        step = unrolled_erk_step(SOLVERS[name]().tableau, vf)
        step(0.0, 0.1, jnp.ones(2), -jnp.ones(2), None)
        assert len(calls) == throughput.EVALS_PER_STEP[name], name


def test_lane_step_ab_smoke(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "")  # lane_step appends its one-thread flags: undone after the test
    import lane_step

    r = lane_step.main(["--n", "3", "--lanes", "2", "--repeats", "1", "--solvers", "tsit5"])["solvers"]["tsit5"]
    assert r["labels_agree"] and r["max_abs_x_end_diff"] < 1e-6
    assert r["speedup"] > 0 and r["unrolled_traj_per_s"] > 0 and r["diffrax_step_traj_per_s"] > 0


@pytest.mark.numba
@needs_numba
def test_numba_field_is_the_tools_to_rounding():
    from conftest import random_states

    import lbcs_jax as lb
    from lbcs_jax.formulation import FORMULATIONS

    vf = FORMULATIONS["barrier"].vector_field
    for n in (1, 2):
        p = lb.scenario(n).params
        states = np.concatenate(
            [
                random_states(p, 20, seed=90 + n, tilt=0.5),
                random_states(p, 20, seed=95 + n, tilt=0.99, vel_frac=0.999999),
            ]
        )
        ys = [throughput.to_barrier_np(np.asarray(x), p) for x in states]
        # At the target with the velocities 1e-13 from their bounds, D² ~ γ·ε², so ε itself matters
        # (a read past the parameter vector once replaced ε and passed the random states by luck).
        at_target = np.concatenate([np.zeros(3), [0.01, -0.02, 0.03], np.full(6, 15.0) * [1, -1, 1, 1, -1, 1]])
        for y in [*ys, at_target]:
            want = np.asarray(vf(y, p))
            np.testing.assert_allclose(
                numba_baseline.field_np(y, p), want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want))
            )


@pytest.mark.numba
@needs_numba
def test_numba_dop853_is_scipys_dop853():
    from scipy.integrate import solve_ivp

    # The stiff workload (δ3 = 1000) over 1 s: an over-damped approach, no crossing of the target at the
    # velocity bound. There (the benign workload) DOP853 runs into steps of 1e-15 s and gets through or
    # fails by rounding luck — scipy's and this loop's rounding differ — which the benchmark reports as
    # failed samples (numba_rows' n_failed).
    params, x0s, _ = throughput.workload("stiff", 3)
    t1 = 1.0
    f = throughput.numpy_barrier_closed_loop(params)
    field, dop853, _, _ = numba_baseline.compiled(boundscheck=True)
    tab = numba_baseline._tableau()
    for x0 in x0s:
        y0 = throughput.to_barrier_np(np.asarray(x0), params)
        sol = solve_ivp(f, (0.0, t1), y0, method="DOP853", rtol=1e-8, atol=1e-10)
        y, steps, _, ok = dop853(y0.copy(), numba_baseline.param_vector(params), t1, 1e-8, 1e-10, 10**6, *tab)
        assert ok and abs(steps - (sol.t.size - 1)) <= 2  # the same method; summation order differs
        np.testing.assert_allclose(y, sol.y[:, -1], rtol=1e-6, atol=1e-8)


@pytest.mark.numba
def test_rhs_layouts_field_is_the_tools_and_shows_the_copied_sines(monkeypatch, tmp_path):
    """benchmarks/rhs_layouts.py: its struct-of-arrays field (with and without fusion boundaries) is the
    tool's barrier field to rounding, the boundaries leave XLA fewer sines and cosines than the
    plain copy, and a tiny run writes every field of its report."""
    monkeypatch.setenv("XLA_FLAGS", "")  # rhs_layouts appends its one-thread flags: undone after the test
    import rhs_layouts

    import lbcs_jax as lb

    p = lb.scenario(1).params
    assert rhs_layouts.max_relative_difference(p, n=64) < 1e-13
    counts = rhs_layouts.op_counts(p, lanes=8)
    trig = {k: v["sine"] + v["cosine"] for k, v in counts.items()}
    assert 9 <= trig["soa_boundaries"] < trig["soa"], trig
    out = tmp_path / "r.json"
    rhs_layouts.main(["--widths", "2", "--rounds", "1", "--evals", "200", "--json", str(out)])
    report = json.loads(out.read_text())
    assert set(report["ns_per_lane"]["2"]) == {"lanes", "shared_params", "transposed", "soa", "soa_boundaries"}
    assert all(v > 0 for v in report["ns_per_lane"]["2"].values()) and report["arithmetic_floor_ns"] > 0


def test_roa_lanes_benchmark_smoke(tmp_path):
    """benchmarks/roa_lanes.py at tiny size: both engines, the same answers, every field."""
    import roa_lanes

    out = tmp_path / "c.json"
    report = roa_lanes.main(["--n", "4", "--t1", "0.5", "--lanes", "2", "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    rows = report["rows"]
    assert [r["lanes"] for r in rows] == [None, 2] and [r["chunk_size"] for r in rows] == [1, 2]
    assert all(r["same_answers"] and r["wall_s"] > 0 and r["steps"] > 0 for r in rows)
    assert rows[0]["answers"]["reaches"] == rows[1]["answers"]["reaches"]
    assert "| chunks of 2, 2 lanes |" in roa_lanes.markdown_table(report)


def test_roa_study_vs_rev_reads_both_versions_answers(tmp_path, monkeypatch):
    """benchmarks/roa_study_vs_rev.py without the studies (≈ 6.5 min): its readers on two fabricated
    study folders (an old one without questions), the start check, the table and the argument split."""
    import roa_study_vs_rev as rv

    counts = {"converged": 1, "not_converged": 2, "max_steps": 28, "unresolved": 0, "left_domain": 1}
    old = {"Table 1, at rest": {"counts": counts, "roa_fraction": None}}
    q = {"reaches": {"n_yes": 32, "n_no": 0, "n_unresolved": 0}, "t1": 60.0}
    new = {"Table 1, at rest": {"counts": counts, "roa_fraction": 0.25, "questions": q}}
    x0 = np.arange(24.0).reshape(2, 12)
    for name, study, x in (("old", old, x0), ("new", new, x0 + 1.0)):
        (tmp_path / name / "row00").mkdir(parents=True)
        (tmp_path / name / "study.json").write_text(json.dumps(study))
        np.savez(tmp_path / name / "row00" / "samples.npz", x0s=x)
    assert rv._rows(tmp_path / "old")["Table 1, at rest"]["questions"] == {}
    assert rv._rows(tmp_path / "new")["Table 1, at rest"]["questions"] == {"reaches": [32, 0, 0]}
    assert not rv._same_starts(tmp_path / "old", tmp_path / "new")
    assert rv._same_starts(tmp_path / "new", tmp_path / "new")
    assert not rv._same_starts(tmp_path / "empty", tmp_path / "new")  # rows missing on one side
    report = {"rev": "124b3fd" + "0" * 33, "old_wall_s": 800.0, "new_wall_s": 40.0, "speedup": 20.0}
    report |= {"new_warm_wall_s": 20.0, "speedup_warm": 40.0, "warm_same_answers": True}
    report |= {"same_starts": False, "old": rv._rows(tmp_path / "old"), "new": rv._rows(tmp_path / "new")}
    table = rv.markdown_table(report)
    assert (
        "(20.0x)" in table
        and "20.0 s (40.0x, the same answers: True)" in table
        and "| Table 1, at rest | 1/2/28 + left_domain 1, attracted n/a; no questions |" in table
    )
    assert "1/2/28 + left_domain 1, attracted 0.25; reaches 32/0/0 |" in table
    seen = {}
    monkeypatch.setattr(rv, "compare", lambda rev, args, **kw: seen.update(rev=rev, args=args, **kw) or report)
    rv.main(["--rev", "abc", "--new-lateral", "full", "--json", str(tmp_path / "r.json"), "--", "--n", "2"])
    assert (seen["rev"], seen["args"], seen["new_lateral"]) == ("abc", ["--n", "2"], "full")
    assert json.loads((tmp_path / "r.json").read_text())["speedup"] == 20.0
    rv.main([])
    assert seen["args"] == rv.STUDY_ARGS and seen["new_lateral"] == "full"


def test_roa_study_vs_rev_refuses_a_checkout_that_changed_while_it_ran(tmp_path, monkeypatch):
    """The report names the commit (and its diff) from before the studies ran: an edit meanwhile
    raises instead of being credited to that commit (git and the studies stubbed)."""
    import types

    import roa_study_vs_rev as rv

    diffs = iter(["", "an edit"])
    monkeypatch.setattr(rv, "_git", lambda *args, cwd=None: next(diffs) if args[0] == "diff" else "abc")
    monkeypatch.setattr(rv, "_run_study", lambda *args: 1.0)
    monkeypatch.setattr(rv.subprocess, "run", lambda *args, **kw: types.SimpleNamespace(returncode=0))
    with pytest.raises(RuntimeError, match="changed while the studies ran"):
        rv.compare("abc", [], work=tmp_path)
