"""The robust objective through the implemented loop (lbcs_jax.robust_tune), checked against what does not
come from it: central finite differences of the loss, single runs of ``simulate_implemented`` reduced by
numpy, and the margin the tuned gains achieve in those single runs.

The case: scenario 1's gains (Table 1) at 500 Hz zero-order hold, plant mass ±10 % with the 2 m/s side wind
of ``robustness_claim.wind_force`` (0.245 N), no rotor limits; two starts 1 m from τ along x and along y,
rolled and pitched 0.2 rad, at rest; 1.2 s. Table 1 violates in all four runs: with mass −10 % through u
at 0.069 s (δ3 = 1000 /s against a 2 ms hold), the others through the lateral speed bounds at 0.97–1.12 s.
"""

import json
import re

import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax import robust_tune
from lbcs_jax.implemented_sweep import take_implementation
from lbcs_jax.robust_tune import (
    RobustWeights,
    check_robust_gradient,
    evaluate_robust,
    period_settings,
    robust_loss_and_grad,
    robust_loss_at,
    sample_implementations,
)
from lbcs_jax.robustness_claim import ROBUSTNESS_CONDITIONS, wind_force
from lbcs_jax.sampled import simulate_implemented
from lbcs_jax.tune import make_optimizer, pack_gains

T1 = 1.2
PARAMS = lb.scenario(1).params


def _starts():
    tau = np.asarray(PARAMS.target.tau)
    x0s = np.zeros((2, 12))
    x0s[0, :3] = tau + (1.0, 0.0, 0.0)
    x0s[1, :3] = tau + (0.0, 1.0, 0.0)
    x0s[:, 3:5] = 0.2
    return x0s


X0S = _starts()
IMPS = sample_implementations(2, rotor_limits=False)


def _independent_scores(params, imps, x0s=X0S, t1=T1):
    """s_r of every start × implementation from single ``simulate_implemented`` runs, by numpy: the
    smallest 1 − (x/b)² over the period starts before the stop (and the end of a run that kept D(L)), or
    −(1 − t_v/T) for a violated run."""
    b = np.r_[np.asarray(params.limits.angle_max), np.asarray(params.limits.vel_max)]
    n_imp = np.shape(imps.seed)[0]
    out = np.zeros((len(x0s), n_imp))
    for i, x0 in enumerate(x0s):
        for j in range(n_imp):
            imp = take_implementation(imps, j)
            run = simulate_implemented(x0, params, t1, implementation=imp, settings=period_settings(t1, 500.0))
            if run.violation is not None:
                out[i, j] = -(1.0 - run.violation[0] / t1)
            else:
                xs = np.asarray(run.xs)[np.asarray(run.valid)]
                out[i, j] = np.min(1.0 - (xs[:, 3:12] / b) ** 2)
    return out


def test_the_implementations_are_the_stated_conditions():
    c = ROBUSTNESS_CONDITIONS
    imps = sample_implementations(4, seed=3)
    assert np.allclose(imps.m_factor[:2], (1 + c.mass_error, 1 - c.mass_error))
    assert np.all(np.abs(imps.m_factor - 1) <= c.mass_error + 1e-15)
    assert np.allclose(imps.wind[:2], wind_force(c))
    assert np.all(np.linalg.norm(imps.wind, axis=1) <= np.linalg.norm(wind_force(c)) + 1e-15)
    assert np.all(imps.control_rate_hz == c.control_rate_hz) and np.all(imps.thrust_to_weight == c.thrust_to_weight)
    assert len(set(imps.seed.tolist())) == 4
    again = sample_implementations(4, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(imps, again, strict=True))
    assert sample_implementations(2, rotor_limits=False).thrust_to_weight is None


def test_scores_are_single_runs_reduced_by_hand_and_see_the_mismatch():
    """Catches an objective that ignores the implementation's mismatch (or wind): the scores of the
    batched, vmapped objective equal single runs under each implementation, and differ from single runs
    with the mismatch and wind removed."""
    r = evaluate_robust(PARAMS, X0S, T1, IMPS)
    got = np.array([[np.nan if v is None else v for v in row] for row in r["violation_time_s"]])
    assert r["n_violated"] == 4 and np.all(np.isfinite(got))
    res = robust_loss_at(PARAMS, X0S, T1, IMPS)
    want = _independent_scores(PARAMS, IMPS)
    np.testing.assert_allclose(np.asarray(res.score), want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(r["robust_margin"]), want, rtol=0, atol=1e-9)
    assert float(res.worst_margin) == pytest.approx(want.min(), abs=1e-9)
    ideal_plant = IMPS._replace(m_factor=np.ones(2), wind=np.zeros((2, 3)))
    assert np.max(np.abs(_independent_scores(PARAMS, ideal_plant) - want)) > 0.1  # the check would see it
    assert r["earliest_violation_s"] == pytest.approx(0.0689, abs=1e-3)  # mass −10 %, through u


def test_gradient_matches_central_differences_and_a_gradient_without_the_mismatch_does_not():
    c = check_robust_gradient(PARAMS, X0S, T1, IMPS, step=1e-4)
    assert not c["violated_changed"]
    assert c["fd_consistency"] < 1e-3
    assert c["rel_err"] < 1e-5
    # planted: the gradient taken with the mismatch and wind dropped (the loss kept)
    ideal_plant = IMPS._replace(m_factor=np.ones(2), wind=np.zeros((2, 3)))
    _, g_bad = robust_loss_and_grad(pack_gains(PARAMS), X0S, PARAMS, T1, ideal_plant)
    fr = np.asarray(c["fd_richardson"])
    assert np.max(np.abs(np.asarray(g_bad) - fr)) / np.max(np.abs(fr)) > 1e-2


def _one_step(weights):
    res = lb.tune_robust(
        PARAMS,
        X0S,
        T1,
        implementations=IMPS,
        steps=1,
        weights=weights,
        optimizer=make_optimizer(learning_rate=0.3),
        progress=False,
    )
    return res, _independent_scores(res.final_params, IMPS)


def test_one_step_raises_the_worst_margin_in_single_runs_and_a_flipped_sign_lowers_it(monkeypatch):
    """The tuned gains' worst robust margin, measured by single runs (not by the objective), rises from
    Table 1's; planted: the margin term with its sign flipped (a weight the checks refuse, let through)
    makes the same step lower it."""
    start = _independent_scores(PARAMS, IMPS).min()
    res, after = _one_step(RobustWeights())
    assert res.stopped == "steps" and len(res.history) == 2
    assert res.history[0]["worst_margin"] == pytest.approx(start, abs=1e-9)
    assert after.min() > start + 0.3  # the early u crossing is gone
    assert res.best_step == 1 and res.history[1]["loss"] < res.history[0]["loss"]
    assert "worst margin" in repr(res)
    monkeypatch.setattr(robust_tune, "check_weights", lambda w: w)
    _, flipped = _one_step(RobustWeights(margin=-1.0, violation=0.0, position=0.0))
    assert flipped.min() < start


def test_bad_inputs_are_refused_in_one_line():
    one = take_implementation(IMPS, 0)
    th = pack_gains(PARAMS)
    cases = [
        (dict(implementations=one), "must be a batch"),
        (dict(t1=-1.0), "t1 must be"),
        (dict(x0s=X0S[0]), "x0s must have shape"),
        (dict(weights=RobustWeights(sharpness=0.0)), "sharpness"),
        (dict(theta=th[:3]), "theta must have shape"),
        (dict(implementations=IMPS._replace(control_rate_hz=np.array([500.0, 250.0]))), "one control_rate_hz"),
    ]
    for change, msg in cases:
        kw = dict(theta=th, x0s=X0S, params=PARAMS, t1=T1, implementations=IMPS) | change
        with pytest.raises(ValueError, match=msg) as e:
            robust_loss_and_grad(
                kw.pop("theta"), kw.pop("x0s"), kw.pop("params"), kw.pop("t1"), kw.pop("implementations"), **kw
            )
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="steps"):
        lb.tune_robust(PARAMS, X0S, T1, implementations=IMPS, steps=-1, progress=False)
    with pytest.raises(ValueError, match="n must be"):
        sample_implementations(0)
    assert jnp.asarray(th).shape == (6,)


# ---- lbcs tune with an [implementation] table -----------------------------------------------------

ROBUST_TOML = """
scenario = 1
t1 = 0.05
[sampler]
kind = "uniform"
coords = ["x", "z"]
low = [-0.5, -0.5]
high = [0.5, 0.5]
[train]
n = 2
n_implementations = 2
[heldout]
n = 1
n_implementations = 2
[implementation]
control_rate_hz = 500
m_factor = { uniform = [0.9, 1.1] }
wind = [0.245, 0.0, 0.0]
[loss]
position = 0.5
[optimizer]
learning_rate = 0.2
steps = 1
"""


def test_cli_tune_with_an_implementation_table_is_tune_robust_on_the_configs_draws(tmp_path, capsys):
    """``lbcs tune`` with ``[implementation]`` runs lb.tune_robust on the config's starts and implementations
    (catches a table drawn with the wrong seed or count, weights or learning rate not passed, the held-out
    part evaluated on the training draws), and its gradient check passes."""
    from lbcs_jax.cli import main
    from lbcs_jax.tune_config import build_implementations, build_tune_inputs, load_tune_config

    cfg_path = tmp_path / "robust.toml"
    cfg_path.write_text(ROBUST_TOML)
    assert main(["tune", str(cfg_path), "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    assert "held-out worst robust margin" in capsys.readouterr().out
    got = json.loads((tmp_path / "run" / "result.json").read_text())
    cfg = load_tune_config(cfg_path)
    params, train, val = build_tune_inputs(cfg)
    imps, val_imps = build_implementations(cfg)
    assert np.asarray(imps.m_factor).shape == (2,) and not np.array_equal(imps.m_factor, val_imps.m_factor)
    want = lb.tune_robust(
        params,
        train,
        0.05,
        implementations=imps,
        weights=RobustWeights(position=0.5),
        optimizer=make_optimizer(learning_rate=0.2),
        steps=1,
        progress=False,
    )
    assert got["best"]["gains"] == want.gains("best") and got["best"]["step"] == want.best_step
    held = evaluate_robust(want.best_params, val, 0.05, val_imps, weights=RobustWeights(position=0.5))
    assert got["best"]["heldout"]["loss"] == pytest.approx(held["loss"], rel=1e-12)
    assert main(["tune", str(cfg_path), "--out", str(tmp_path / "grad"), "--check-grad"]) == 0


@pytest.mark.parametrize(
    "change, key",
    [
        (("control_rate_hz = 500\n", ""), "implementation.control_rate_hz"),
        (("[loss]\nposition = 0.5\n", "[loss]\ntilt = 1.0\n"), "loss.tilt"),
        (("steps = 1\n", "steps = 1\npatience = 3\n"), "optimizer.patience"),
        (("[loss]\n", "[settings]\nn_save = 11\n[loss]\n"), "settings"),
        (("scenario = 1\n", 'scenario = 1\ngradient = "reverse"\n'), "gradient"),
    ],
)
def test_cli_tune_implementation_config_errors_name_the_key(tmp_path, change, key):
    """What does not apply to tuning through the implemented loop is refused, naming the key, in one line."""
    from lbcs_jax.tune_config import load_tune_config

    p = tmp_path / "bad.toml"
    p.write_text(ROBUST_TOML.replace(*change, 1))
    with pytest.raises(ValueError, match=re.escape(f"'{key}'")) as e:
        load_tune_config(p)
    assert "\n" not in str(e.value)


def test_n_implementations_needs_an_implementation_table(tmp_path):
    from lbcs_jax.tune_config import load_tune_config

    p = tmp_path / "bad.toml"
    text = ROBUST_TOML.split("[implementation]")[0] + "[optimizer]\nsteps = 1\n"
    p.write_text(text)
    with pytest.raises(ValueError, match="train.n_implementations"):
        load_tune_config(p)
