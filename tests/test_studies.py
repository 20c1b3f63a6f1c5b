"""Study scripts run at small sizes."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))

import probe_integrators  # noqa: E402


def test_probe_integrators_small(capsys):
    args = ["--scenario", "1", "--t1", "2", "--max-steps", "3000", "--formulation", "barrier", "--config", "tight"]
    rows = probe_integrators.main(args)
    assert len(rows) == len(probe_integrators.TIGHT)
    labels = {r["label"] for r in rows}
    assert labels <= {"not_converged", "max_steps", "lyapunov_increase", "left_domain"}
    assert "label" in capsys.readouterr().out


def test_roa_study_smoke(tmp_path):
    import roa_table1

    rows = roa_table1.main(
        ["--out", str(tmp_path), "--n", "2", "--max-steps", "300", "--t1", "1", "--doc", str(tmp_path / "roa.md")]
    )
    assert len(rows) == 14
    assert all(s["n"] == 2 for _, s in rows)
    assert (tmp_path / "roa.table.md").read_text().count("\n") >= 16
    tight = roa_table1.study_configs(4, 1.0, 300, 2.0, rtol=1e-7)  # --rtol: atol = rtol/100 in every row
    assert all((c["settings"].rtol, c["settings"].atol) == (1e-7, 1e-9) for _, c in tight)
    # the default, lateral full: half a row a chunk in as many lanes; the mirror model: one a chunk
    assert all((c["settings"].lateral, c["chunk_size"], c["lanes"]) == ("full", 2, 2) for _, c in tight)
    mirror = roa_table1.study_configs(4, 1.0, 300, 2.0, lateral="mirror")
    assert all((c["settings"].lateral, c["chunk_size"]) == ("mirror", 1) for _, c in mirror)


def test_realizability_study_smoke(tmp_path):
    import realizability

    rep = realizability.main(["--out", str(tmp_path), "--t1", "3", "--max-steps", "3000", "--n", "2"])
    assert set(rep) >= {"scenario1", "scenario2", "sweep_table1_offsets_2m"}
    assert rep["scenario1"]["paper_model"]["median_lateral_delivered"] is not None
    assert (tmp_path / "realizability.png").stat().st_size > 10_000


def test_tune_study_smoke(tmp_path):
    import tune_delta

    out = tune_delta.main(
        [
            "--out",
            str(tmp_path),
            "--n",
            "2",
            "--steps",
            "1",
            "--scan",
            "2",
            "--n-check",
            "0",
            "--pareto",
            "1",
            "--pareto-margin",
            "--pareto-steps",
            "1",
            "--doc",
            str(tmp_path / "doc" / "tuning.md"),
        ]
    )
    assert len(out["scan"]) == 2 and out["scan"][0]["delta12"] == 0.01
    assert out["tune"]["steps"] == 1 and len(out["pareto"]) == 1
    text = (tmp_path / "doc" / "tuning.md").read_text()
    assert "| held-out loss |" in text and (tmp_path / "doc" / "tune_run" / "before_after.png").exists()


@pytest.mark.numba
def test_probe_crossing_smoke():
    pytest.importorskip("numba")
    import probe_crossing

    rows = probe_crossing.main(["--decades", "1"])
    assert [r["before_crossing_s"] for r in rows] == [1.0, 0.1]
    # the invariant D3/G of docs/numerics.md, and the recorded table's first column
    assert rows[0]["D3_over_G"] == pytest.approx(rows[1]["D3_over_G"], rel=1e-3)
    assert rows[0]["rho2_over_G"] == pytest.approx(2.98e-5, rel=0.01)


def test_mirror_crossing_prototype_on_the_one_metre_start():
    """studies/mirror_crossing.py on the 1-m start (Table 1, ε = 1e-12): through the crossing in
    2.7e5 steps (the full integration needs ≈ 1e7), the vertical channel the 30-digit reduction's,
    and the lateral state put back at the entry's distance with its energy (the mirror law)."""
    import jax.numpy as jnp
    import mirror_crossing
    import numpy as np
    from mp_reference import integrate_vertical

    import lbcs_jax as lb

    p = lb.scenario(1).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([1e-3, -2e-3, -1.0])
    x0[8] = 1.0 - 1e-13
    y0 = mirror_crossing.FORM.to_internal(jnp.asarray(x0), p)
    res = mirror_crossing.mirrored_run(p, y0, 2.0, rtol=1e-8, atol=1e-10, chunk=0.5)
    (c,) = res["crossings"]
    assert c["t_in"] == pytest.approx(0.9, abs=1e-3) and c["t_out"] == pytest.approx(1.1, abs=1e-3)
    assert res["steps"] < 400_000, res["steps"]  # measured 2.7e5, 427 of them inside the ball
    # the exit state is the entry's time-reversal image at the same distance: the same energy (to the
    # drift of D3/G inside the ball; measured 1e-8 and 2e-6)
    assert c["distance_out"] == pytest.approx(c["distance_in"], rel=1e-6)
    e_in, e_out = np.array(c["lateral_energy_in"]), np.array(c["lateral_energy_out"])
    assert np.all(np.abs(e_out / e_in - 1) < 1e-4), (e_in, e_out)
    out, _ = integrate_vertical(-1.0, 1.0 - 1e-13, lb.make_params(l=1e-12), [0.5, 1.5, 2.0], dps=30, order=20)
    for t, e, _, _ in out:
        i = int(np.argmin(np.abs(res["ts"] - t)))
        assert abs(res["ts"][i] - t) < 1e-9 and abs(res["ys"][i, 2] - float(e)) < 1e-8, (t, res["ys"][i, 2] - float(e))


def test_mirror_scan_one_row():
    """studies/mirror_scan.py at its smallest (ε = 1e-2, a gentle crossing): the law kept."""
    import mirror_scan

    (row,) = mirror_scan.main(["--eps", "1e-2", "--rtol", "1e-8", "--solver", "sundman_dp8"])
    assert row["label"] == "not_converged" and row["kept"] is True
    assert abs(row["ratio_x"] - 1) < 0.05 and abs(row["ratio_y"] - 1) < 0.05, row


def test_scenario2_agreement_smoke(tmp_path):
    """studies/scenario2_agreement.py at a 3 s horizon: two pairs agree long before the crossing, and the
    windows split at a crossing."""
    import scenario2_agreement as s2

    out = s2.main(
        ["--out", str(tmp_path), "--t1", "3", "--n-save", "31", "--runs", "sundman_dp5:1e-7", "sundman_dp8:1e-7"]
    )
    assert [r["label"] for r in out["runs"]] == ["not_converged"] * 2 and out["runs"][0]["crossings"] == []
    (pair,) = out["pairs"]
    assert pair["windows"][0]["from"] == 0.0 and pair["windows"][0]["max_dpos"] < 1e-5
    assert (tmp_path / "agreement.json").exists() and (tmp_path / "run_sundman_dp5_1e-7.npz").exists()
    assert s2.windows([90.7], 300.0) == [(0.0, 89.7), (91.7, 300.0)]
    run = {
        "ts": np.arange(5.0),
        "valid": np.ones(5, bool),
        "e": np.array([[3.0, 0, 0], [1, 0, 0], [0.05, 0, 0]] * 2)[:5],
    }
    assert s2.crossings(run) == [2.0]  # the local minimum below 0.1 m


def test_roa_verification_smoke(capsys):
    """studies/roa_verification.py on two samples of the Table 1 config over 0.3 s (before any arrival):
    each run and its partner agree there."""
    import roa_verification

    cfg = str(Path(__file__).resolve().parents[1] / "studies" / "configs" / "roa_table1.toml")
    rows = roa_verification.main([cfg, "--n", "2", "--t1", "0.3"])
    assert len(rows) == 2 and all(r["partner_label"] == r["label"] == "not_converged" for r in rows)
    assert all(np.isnan(t) for r in rows for t in r["parted_at"].values())
    assert all(np.isnan(r["L_parted_at"]) for r in rows)
    out = capsys.readouterr().out
    assert "parted at" in out and "L at nan s" in out


def test_roa_tolerances_smoke(capsys, tmp_path):
    """studies/roa_tolerances.py on two samples over 0.3 s at two tolerances: one pair, its answers, and
    the relay figure; a planted contradiction (the pair's own "yes" set to the other pair's "no") is found."""
    import roa_tolerances

    cfg = str(Path(__file__).resolve().parents[1] / "studies" / "configs" / "roa_table1.toml")
    png = tmp_path / "relay.png"
    answers = roa_tolerances.main([cfg, "--n", "2", "--t1", "0.3", "--rtols", "1e-6", "1e-7", "--plot", str(png)])
    assert list(answers) == [((1e-6, 1e-7), 1e-3)] and png.stat().st_size > 0
    (yes, no) = answers[((1e-6, 1e-7), 1e-3)]["reaches"]
    assert yes.shape == no.shape == (2,) and not np.any(yes & no)
    assert "run 1e-06, partner 1e-07, verify_L_rtol 0.001" in capsys.readouterr().out
    q = answers[((1e-6, 1e-7), 1e-3)]
    assert roa_tolerances._changes(q, q, {"a": q}) == []  # itself: nothing lost, gained or contradicted
    # a planted disagreement: another pair answering every question the other way contradicts exactly
    # the samples q answers (a swapped comparison, other[k][i] for other[k][1 - i], flags every sample)
    flipped = {k: (n, y) for k, (y, n) in q.items()}
    lines = roa_tolerances._changes(q, q, {"a": q, "b": flipped})
    want = [
        f"    {k} {name}: lost [], gained [], contradicted {np.flatnonzero(m).tolist()}"
        for k, (y, n) in q.items()
        for name, m in (("yes", y), ("no", n))
        if m.any()
    ]
    assert lines == want and len(want) >= 3
    s = roa_tolerances.lb.Settings(solver="sundman_dp5")
    with pytest.raises(SystemExit, match="partner"):  # a pair that is not a run and its partner
        roa_tolerances.pair_answers({}, 1e-6, 1e-8, None, s, t1=1.0, verify_L_rtol=1e-3)


def test_robust_tune_study_smoke(tmp_path):
    """studies/robust_tune.py at a tiny size writes its JSON with both gain sets evaluated on held-out runs
    (catches a study that no longer runs against the API it documents)."""
    import robust_tune as study

    out = tmp_path / "rt.json"
    d = study.main(["--steps", "1", "--t1", "0.05", "--n-val", "1", "--cases", "no_rotor_limits", "--json", str(out)])
    case = d["cases"]["no_rotor_limits"]
    assert len(case["history"]) == 2 and set(case["held_out"]) == {"table1", "tuned"}
    assert out.exists() and "no_rotor_limits" in out.read_text()
