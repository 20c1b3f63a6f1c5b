"""benchmarks/sampled_throughput.py and its numba loop (benchmarks/numba_sampled.py): a tiny run writes a
well-formed report; the numba loop is lbcs_jax's implemented loop to rounding."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import numba_sampled  # noqa: E402
import sampled_throughput as st  # noqa: E402

import lbcs_jax as lb  # noqa: E402


def test_quick_run_writes_a_well_formed_report(tmp_path):
    """``--quick`` (4 starts over 1 s, the lbcs_jax side): every field present and sane, every start runs
    the whole horizon, and the table shows the report's numbers. Catches: a workload whose runs leave D(L)
    (full_horizon_fraction < 1, labels other than converged/not_converged), a rate or compile time that is
    not measured (≤ 0 or missing), a report the table does not show."""
    out = tmp_path / "s.json"
    report = st.main(["--quick", "--no-numba", "--json", str(out)])
    d = json.loads(out.read_text())
    assert d == json.loads(json.dumps(report))
    assert d["workload"]["n"] == 4 and d["workload"]["t1_s"] == 1.0 and d["workload"]["periods_per_traj"] == 500
    assert d["workload"]["rate_hz"] == 500.0 and d["workload"]["thrust_to_weight"] == 2.0
    j = d["lbcs_jax"]
    assert j["traj_per_s"] > 0 and j["wall_s"] > 0 and j["compile_s"] > 0 and j["ns_per_period_per_core"] > 0
    assert 1 <= j["workers"] <= d["machine"]["usable_cores"] and j["workers"] * j["chunk"] >= 4
    assert sum(j["labels"].values()) == 4 and set(j["labels"]) <= {"converged", "not_converged"}
    assert j["full_horizon_fraction"] == 1.0
    assert 0 <= j["mean_saturation_fraction"] <= j["fraction_with_saturation"] <= 1
    assert d["numba"] == {"error": "skipped"} and "lbcs_jax_sweep_implemented" not in d
    assert d["machine"]["usable_cores"] >= 1 and d["machine"]["jax"]
    assert len(d["loadavg_before"]) == 3 and len(d["loadavg_after"]) == 3
    table = st.markdown_table(d)
    assert f"| 4 starts × 1 s at 500 Hz with rotor limits | {j['traj_per_s']:.1f} ({j['workers']}) | n/a |" in table


def test_quick_sets_the_small_run():
    """``--quick`` replaces --n, --t1 and --sweep-n; the defaults are the documented row. Catches a quick
    run that is not small (a test that takes the full benchmark's minutes) or a default that is not the row."""
    a = st.parse_args(["--quick", "--n", "5000"])
    assert (a.n, a.t1, a.sweep_n) == (4, 1.0, 0)
    a = st.parse_args([])
    assert (a.n, a.t1, a.sweep_n) == (1000, 60.0, 250)


def test_full_horizon_and_agreement_on_hand_built_rows():
    """The report's reductions on made-up rows, answers by hand. Catches: a violated or stopped run counted
    as running the whole horizon; a label mismatch or a final-state difference that is not reported."""
    labels = np.array(["converged", "violated", "not_converged", "nonfinite", "converged"], dtype=object)
    t_end = np.array([60.0, 60.0, 60.0 + 1e-12, 60.0, 12.0])
    assert st.full_horizon(labels, t_end, 60.0).tolist() == [True, False, True, False, False]
    x = np.ones((3, 12))
    y = x.copy()
    y[1, 4] += 2e-9  # an angle, relative to the state's largest entry (1)
    y[2, 0] += 3e-9  # a position
    ag = st.agreement(x, ["converged"] * 3, y, ["converged", "violated", "converged"])
    assert ag["labels_equal_fraction"] == pytest.approx(2 / 3)
    assert ag["max_rel_final_state_diff"] == pytest.approx(3e-9)
    assert ag["max_abs_final_angle_diff_rad"] == pytest.approx(2e-9)
    assert ag["max_abs_final_position_diff_m"] == pytest.approx(3e-9)


@pytest.mark.numba
def test_numba_loop_is_lbcs_jaxs_implemented_loop():
    """The numba loop (written from the paper) against ``lb.simulate_implemented`` on the benchmark's
    starts over 3 s, a start that saturates the rotors, and two that must violate (a 1 cm lateral offset
    through the u bound; thrust-to-weight 0.5, every rotor at Ω_max): final states to 1e-9 relative, the
    same label, periods, held samples, clipped periods, violated constraint and time. Catches, on either
    side: a sign or factor error in eq. (30) or eq. (6), another rotor rule (a clip that does not keep the
    thrust's direction, the lower clip missing), an input evaluated between samples instead of held, a
    D(L) check a step late or at the wrong bound, a wrong label."""
    pytest.importorskip("numba")
    params, x0s, _, rate, tw = st.workload(3)
    lateral = x0s[0].copy()
    lateral[0] += 0.01
    below = x0s[0].copy()
    below[2] = float(params.target.tau[2]) - 1.0  # needs more than the thrust budget: clipped periods
    cases = [(x, tw) for x in (*x0s, below, lateral)] + [(x0s[1], 0.5)]
    t1 = 3.0
    for x0, ttw in cases:
        nb = numba_sampled.run(params, x0[None], t1, rate_hz=rate, thrust_to_weight=ttw, boundscheck=True)
        r = lb.simulate_implemented(x0, params, t1, implementation=st.implementation(rate, ttw))
        x_end = np.asarray(r.x_end)
        assert nb["label"][0] == r.label
        assert nb["n_samples"][0] == int(r.n_samples) and nb["n_held"][0] == int(r.n_held)
        assert nb["n_sat"][0] == round(float(r.saturation_fraction) * int(r.n_samples))
        np.testing.assert_allclose(nb["t_end"][0], float(r.t_end), rtol=0, atol=1e-12)
        scale = np.max(np.abs(x_end))
        np.testing.assert_allclose(nb["x_end"][0], x_end, rtol=0, atol=1e-9 * scale)
        if r.violation is None:
            assert nb["violation_constraint"][0] == -1 and math.isnan(nb["violation_time"][0])
        else:
            assert numba_sampled.CONSTRAINTS[nb["violation_constraint"][0]] == r.violation[1]
            np.testing.assert_allclose(nb["violation_time"][0], r.violation[0], rtol=0, atol=1e-9)
    labels = [
        numba_sampled.run(params, x[None], t1, rate_hz=rate, thrust_to_weight=w, boundscheck=True)["label"][0]
        for x, w in cases
    ]
    assert labels[-2:] == ["violated", "violated"] and "violated" not in labels[:-2]
    below_run = numba_sampled.run(params, below[None], t1, rate_hz=rate, thrust_to_weight=tw, boundscheck=True)
    assert below_run["n_sat"][0] > 0  # the saturating start did saturate
