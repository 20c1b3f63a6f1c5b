"""Gradient tuning (issue 5): gradients vs finite differences, recovery of known gains,
masking of untrusted samples, no recompiles, checkpoint/resume, the CLI."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.tune import (
    DEFAULT_WEIGHTS,
    TUNE_SETTINGS,
    LossWeights,
    check_gradient,
    evaluate,
    make_optimizer,
    pack_gains,
    parameter_names,
    trajectory_loss_terms,
    unpack_gains,
)
from lbcs_jax.tune_loss import batch_loss_jit, loss_and_grad_jit

# Smooth set-up (docs/studies/tuning.md): Table 1 with δ1 = δ2 = 1000, where every start
# below converges without chatter.
BENIGN_DELTA = (1000.0, 1000.0, 1000.0, 2.0, 1.0, 5.0)
T = 5.0
SETTINGS = TUNE_SETTINGS._replace(n_save=51)


def starts(n, seed, params):
    rng = np.random.default_rng(seed)
    x0s = np.zeros((n, 12))
    x0s[:, :3] = np.asarray(params.target.tau) + rng.uniform(-1, 1, (n, 3))
    x0s[:, 3:6] = rng.uniform(-0.3, 0.3, (n, 3))
    return x0s


@pytest.fixture(scope="module")
def benign():
    return lb.scenario(1, delta=BENIGN_DELTA).params


def test_pack_unpack_round_trip(benign):
    th = pack_gains(benign, groups=("xi", "delta"))
    assert th.shape == (9,)
    p = unpack_gains(th + 0.0, benign, groups=("xi", "delta"))
    np.testing.assert_allclose(p.gains.delta, benign.gains.delta, rtol=1e-15)
    np.testing.assert_allclose(p.gains.xi, benign.gains.xi, rtol=1e-15)
    assert parameter_names(("xi",)) == ["xi[0]", "xi[1]", "xi[2]"]
    with pytest.raises(ValueError, match="groups"):
        pack_gains(benign, groups=("kappa",))


def test_gradient_matches_finite_differences(benign):
    # Tight tolerances so that the loss is resolved far below the FD step's effect.
    s = SETTINGS._replace(rtol=1e-11, atol=1e-13, max_steps=50_000)
    w = LossWeights(effort=1e-6)
    c = check_gradient(benign, starts(2, 0, benign), T, settings=s, weights=w, step=1e-3)
    assert c["n_trusted"] == 2 and not c["trusted_changed"]
    assert c["fd_consistency"] < 1e-3, c  # the loss is smooth at this scale
    assert c["rel_err"] <= 1e-4, c
    assert np.all(np.abs(c["grad"]) > 0)


def test_terms_against_independent_quadrature(benign):
    # The position and tilt terms are trapezoid sums; recompute them from a plain simulate.
    x0 = starts(1, 3, benign)[0]
    tr = lb.simulate(x0, benign, T, settings=SETTINGS)
    terms = np.asarray(trajectory_loss_terms(tr, benign, T, SETTINGS))
    e = np.asarray(tr.xs[:, :3]) - np.asarray(benign.target.tau)
    ts = np.asarray(tr.ts)
    np.testing.assert_allclose(terms[0], np.trapezoid(np.sum(e * e, 1), ts) / T, rtol=1e-9)
    np.testing.assert_allclose(terms[1], np.trapezoid(tr.xs[:, 3] ** 2 + tr.xs[:, 4] ** 2, ts) / T, rtol=1e-12)
    m = np.asarray(jax.vmap(lb.paper.domain_margins, (0, None))(tr.xs, benign))
    full = np.r_[0.5 * np.asarray(benign.limits.angle_max) ** 2, 0.5 * np.asarray(benign.limits.vel_max) ** 2]
    b = -np.log(m / full)
    assert b.mean() - 1e-9 <= terms[2] <= b.max() + 1e-9  # a soft max lies between mean and max
    assert terms[4] == 0.0


def test_masking_drops_untrusted_samples_exactly(benign):
    # A step cap between the samples' step counts makes one sample `max_steps`.
    x0s = starts(3, 0, benign)
    steps = np.asarray(batch_loss_jit(pack_gains(benign), jnp.asarray(x0s), benign, T, settings=SETTINGS).num_steps)
    order = np.argsort(steps)
    cap = int((steps[order[1]] + steps[order[2]]) // 2)
    s = SETTINGS._replace(max_steps=cap)
    th = pack_gains(benign)
    r_all, g_all = loss_and_grad_jit(th, jnp.asarray(x0s), benign, T, settings=s)
    keep = np.sort(order[:2])
    r_ok, g_ok = loss_and_grad_jit(th, jnp.asarray(x0s[keep]), benign, T, settings=s)
    assert lb.OUTCOMES[int(r_all.outcome[order[2]])] == "max_steps"
    assert int(r_all.n_trusted) == 2
    assert np.all(np.isfinite(g_all))
    np.testing.assert_allclose(g_all, g_ok, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(r_all.loss, r_ok.loss, rtol=1e-12)
    ev = evaluate(benign, x0s, T, settings=s)
    assert ev["n_masked"] == 1 and ev["counts"]["max_steps"] == 1


def test_masking_drops_non_finite_tangents(benign):
    # A start whose state is NaN: its tangents are NaN too. Multiplying them by a zero weight
    # would poison the sum (0·NaN = NaN); the mask must drop them.
    x0s = starts(2, 0, benign)
    bad = x0s[0].copy()
    bad[0] = np.nan
    s = SETTINGS._replace(max_steps=2000)
    th = pack_gains(benign)
    r_all, g_all = loss_and_grad_jit(th, jnp.asarray(np.vstack([bad, x0s])), benign, T, settings=s)
    r_ok, g_ok = loss_and_grad_jit(th, jnp.asarray(x0s), benign, T, settings=s)
    assert not bool(r_all.trusted[0]) and int(r_all.n_trusted) == int(r_ok.n_trusted)
    assert np.all(np.isfinite(g_all))
    np.testing.assert_allclose(g_all, g_ok, rtol=1e-12, atol=1e-15)


def test_early_stopping_prefers_fewer_masked(benign):
    # An over-large first step (Adam moves every log gain by ±lr) drives δ1, δ2 from 1000 to
    # ~135, where starts chatter and are masked: the best row must stay the initial one, and
    # patience 1 stops the run there.
    tr, va = starts(3, 0, benign), starts(3, 1, benign)
    res = lb.tune(
        benign,
        tr,
        va,
        T,
        settings=SETTINGS,
        optimizer=make_optimizer(learning_rate=2.0),
        patience=1,
        steps=5,
        progress=False,
    )
    assert res.stopped == "early_stopping" and len(res.history) == 2 and res.best_step == 0
    h = res.history
    assert h[1]["val"]["n_masked"] > h[0]["val"]["n_masked"] or h[1]["val"]["loss"] >= h[0]["val"]["loss"]
    np.testing.assert_allclose(res.best_params.gains.delta, benign.gains.delta, rtol=1e-14)


def test_tuning_recovers_known_gains(benign):
    # Reference trajectories from known gains; start from perturbed gains; the reference
    # term alone has its minimum (0) at the known gains.
    truth = benign._replace(gains=benign.gains._replace(delta=jnp.asarray([300.0, 500.0, 800.0, 3.0, 2.0, 4.0])))
    x0s = starts(3, 1, benign)
    ref = np.stack([np.asarray(lb.simulate(x, truth, T, settings=SETTINGS).xs) for x in x0s])
    start = truth._replace(gains=truth.gains._replace(delta=truth.gains.delta * jnp.exp(jnp.asarray([0.3, -0.3] * 3))))
    w = LossWeights(position=0.0, tilt=0.0, margin=0.0, reference=1.0)
    res = lb.tune(
        start,
        x0s,
        x0s,
        T,
        settings=SETTINGS,
        weights=w,
        optimizer=make_optimizer("adam", learning_rate=0.05, schedule="cosine", steps=120),
        steps=120,
        patience=200,
        progress=False,
        train_ref=ref,
        val_ref=ref,
    )
    got = np.asarray(res.best_params.gains.delta)
    rel = np.abs(got / np.asarray(truth.gains.delta) - 1)
    assert res.history[-1]["val"]["loss"] < 1e-3 * res.history[0]["val"]["loss"]
    assert np.all(rel < 0.05), (got, rel)


def test_study_config_loss_decreases_without_recompiling():
    from pathlib import Path

    from lbcs_jax.tune_config import build_tune_inputs, load_tune_config

    cfg = load_tune_config(Path(__file__).parents[1] / "studies" / "configs" / "tune_delta.toml")
    cfg["train"]["n"] = cfg["heldout"]["n"] = 2
    params, tr, va = build_tune_inputs(cfg)
    before = loss_and_grad_jit._cache_size(), batch_loss_jit._cache_size()
    kw = dict(settings=cfg["settings"], progress=False, optimizer=make_optimizer(learning_rate=0.1))
    res = lb.tune(params, tr, va, cfg["t1"], weights=cfg["loss"], steps=3, **kw)
    # One trace of the gradient and one of the held-out evaluation for all steps.
    assert loss_and_grad_jit._cache_size() - before[0] <= 1 and batch_loss_jit._cache_size() - before[1] <= 1
    losses = [r["train"]["loss"] for r in res.history]
    assert len(losses) == 4 and losses[1] < losses[0] and losses[2] < losses[0]
    # Weights are traced values, not static: new weights do not recompile either.
    lb.tune(params, tr, va, cfg["t1"], weights=cfg["loss"]._replace(tilt=5.0), steps=1, **kw)
    evaluate(params, va, cfg["t1"], settings=cfg["settings"], weights=cfg["loss"])
    assert loss_and_grad_jit._cache_size() - before[0] <= 1 and batch_loss_jit._cache_size() - before[1] <= 1


def test_checkpoint_resume_is_identical(benign, tmp_path):
    tr, va = starts(2, 0, benign), starts(2, 1, benign)
    full = lb.tune(benign, tr, va, T, settings=SETTINGS, steps=4, progress=False)
    d = tmp_path / "ck"

    class Interrupt(Exception):
        pass

    def stop_at_3(row):
        if row["step"] == 3:
            raise Interrupt

    with pytest.raises(Interrupt):
        lb.tune(
            benign,
            tr,
            va,
            T,
            settings=SETTINGS,
            steps=4,
            progress=False,
            checkpoint_dir=d,
            checkpoint_every=1,
            callback=stop_at_3,
        )
    hist = json.loads((d / "history.json").read_text())
    assert [r["step"] for r in hist] == [0, 1, 2] and "stopped" not in hist[-1]
    resumed = lb.tune(benign, tr, va, T, settings=SETTINGS, steps=4, progress=False, checkpoint_dir=d)
    assert [r["step"] for r in resumed.history] == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(resumed.final_params.gains.delta, full.final_params.gains.delta)
    assert [r["train"]["loss"] for r in resumed.history] == [r["train"]["loss"] for r in full.history]
    # A finished run is final: asking again returns it without new steps.
    again = lb.tune(benign, tr, va, T, settings=SETTINGS, steps=4, progress=False, checkpoint_dir=d)
    assert len(again.history) == 5 and again.stopped == "steps" and again.wall_time_s >= resumed.history[-1]["wall_s"]
    # ... and one that used up its steps continues when asked for more.
    more = lb.tune(benign, tr, va, T, settings=SETTINGS, steps=5, progress=False, checkpoint_dir=d)
    assert [r["step"] for r in more.history] == [0, 1, 2, 3, 4, 5]
    assert [r["train"]["loss"] for r in more.history[:5]] == [r["train"]["loss"] for r in full.history]
    with pytest.raises(ValueError, match="different tuning problem"):
        lb.tune(benign, tr, va, T, settings=SETTINGS, steps=5, progress=False, checkpoint_dir=d, problem_id="sgd")
    with pytest.raises(ValueError, match="different tuning problem"):
        lb.tune(benign, tr[::-1], va, T, settings=SETTINGS, steps=4, progress=False, checkpoint_dir=d)


def test_cli_tune_and_check_grad(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "\n".join(
            [
                "scenario = 1",
                f"t1 = {T}",
                'groups = ["delta"]',
                "[params]",
                f"delta = {list(BENIGN_DELTA)}",
                "[train]",
                "n = 2",
                "seed = 0",
                "[heldout]",
                "n = 2",
                "seed = 1",
                "[sampler]",
                'coords = ["x", "y", "z", "phi", "theta", "psi"]',
                "low = [-1.0, -1.0, -1.0, -0.3, -0.3, -0.3]",
                "high = [1.0, 1.0, 1.0, 0.3, 0.3, 0.3]",
                "[optimizer]",
                "steps = 2",
                "[settings]",
                "n_save = 51",
            ]
        )
    )
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "lbcs_jax.cli", "tune", str(cfg), "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    res = json.loads((out / "result.json").read_text())
    for k in ("initial", "best", "final", "steps", "wall_time_s", "history", "stopped", "config"):
        assert k in res
    assert res["initial"]["gains"]["delta"] == list(BENIGN_DELTA)
    assert len(res["history"]) == 3
    for f in ("loss.png", "gains.png", "before_after.png"):
        assert (out / f).stat().st_size > 0
    chk = subprocess.run(
        [sys.executable, "-m", "lbcs_jax.cli", "tune", str(cfg), "--out", str(out), "--check-grad"],
        capture_output=True,
        text=True,
    )
    assert chk.returncode == 0, chk.stdout + chk.stderr
    g = json.loads((out / "grad_check.json").read_text())
    assert g["rel_err"] < 1e-3 and "rel_err" in chk.stdout


def test_config_errors_name_the_key(tmp_path):
    from lbcs_jax.tune_config import validate_tune_config

    base = {
        "sampler": {"coords": ["x"], "low": [-1.0], "high": [1.0]},
        "train": {"n": 2},
        "heldout": {"n": 2},
    }
    validate_tune_config(base)
    with pytest.raises(ValueError, match="'loss.tilts'"):
        validate_tune_config({**base, "loss": {"tilts": 1.0}})
    with pytest.raises(ValueError, match="'groups'"):
        validate_tune_config({**base, "groups": ["kappa"]})
    with pytest.raises(ValueError, match="'optimizer.learning_rate'"):
        validate_tune_config({**base, "optimizer": {"learning_rate": -1.0}})
    for bad, key in (
        ({"settings": {"formulation": "nope"}}, "'settings'"),
        ({"settings": {"n_save": 1}}, "'settings'"),
        ({"train": {"n": True}}, "'train.n'"),
        ({"optimizer": {"clip": "a"}}, "'optimizer.clip'"),
        ({"optimizer": {"steps": 0}}, "'optimizer.steps'"),
        ({"sampler": {"coords": ["x"], "low": ["a"], "high": [1.0]}}, "'sampler.low'"),
    ):
        with pytest.raises(ValueError, match=key):
            validate_tune_config({**base, **bad})


def test_to_entry_window_trusts_stalls_after_the_entry_and_integrates_up_to_it(sc1):
    # Table 1's own gains: lateral starts arrive and then stall in the chatter (max_steps). With
    # to_entry the part up to the first entry into r_τ is used; without it the samples are masked.
    p = sc1.params._replace(target=sc1.params.target._replace(radius=jnp.asarray(0.25)))
    x0s = np.zeros((2, 12))
    x0s[:, :3] = np.asarray(p.target.tau) + np.array([[0.8, -0.6, -0.9], [-1.0, 0.7, 0.5]])
    s = SETTINGS._replace(max_steps=4000)
    th = pack_gains(p)
    full = batch_loss_jit(th, jnp.asarray(x0s), p, 3.0, settings=s, weights=DEFAULT_WEIGHTS)
    win = batch_loss_jit(th, jnp.asarray(x0s), p, 3.0, settings=s, weights=LossWeights(to_entry=1.0))
    assert [lb.OUTCOMES[i] for i in np.asarray(full.outcome)] == ["max_steps", "max_steps"]
    assert int(full.n_trusted) == 0 and int(win.n_trusted) == 2
    # independent quadrature of (|e|² − r²)₊ up to the first saved time inside r_τ
    tr = lb.simulate(x0s[0], p, 3.0, settings=s)
    ts, e = np.asarray(tr.ts), np.asarray(tr.xs)[:, :3] - np.asarray(p.target.tau)
    d2 = np.sum(e * e, axis=1)
    k = int(np.argmax(np.asarray(tr.valid) & (d2 <= 0.25**2)))
    assert 0 < k and np.isfinite(ts[k])
    want = np.trapezoid(np.maximum(d2[: k + 1] - 0.25**2, 0.0), ts[: k + 1]) / 3.0
    np.testing.assert_allclose(float(win.terms[0, 0]), want, rtol=1e-6)
    assert float(win.entry_time[0]) == pytest.approx(ts[k])
    # the same window on the one-by-one run, term by term (the batch differs from it by rounding,
    # which moves the ~1e-4 rad attitude noise by more than the position)
    window = jnp.arange(len(ts)) <= k
    terms = np.asarray(trajectory_loss_terms(tr, p, 3.0, s, sharpness=10.0, ref_xs=None, window=window, floor2=0.25**2))
    np.testing.assert_allclose(terms[0], want, rtol=1e-9)
    want_tilt = np.trapezoid(tr.xs[: k + 1, 3] ** 2 + tr.xs[: k + 1, 4] ** 2, ts[: k + 1]) / 3.0
    np.testing.assert_allclose(terms[1], want_tilt, rtol=1e-9)
    everything = np.asarray(trajectory_loss_terms(tr, p, 3.0, s))
    assert everything[0] > 1.05 * terms[0]  # the window does cut the run short


# ---- issue 37 -----------------------------------------------------------------------------------


def test_one_tuning_step_descends_the_training_loss(benign):
    tr = starts(2, 0, benign)
    res = lb.tune(
        benign,
        tr,
        tr,
        T,
        settings=SETTINGS,
        optimizer=make_optimizer("adam", learning_rate=0.01),
        steps=1,
        progress=False,
    )
    h0, h1 = res.history
    g = np.asarray(h0["grad"])
    step = np.asarray(h1["theta"]) - np.asarray(h0["theta"])
    assert np.all(g != 0) and np.all(np.sign(step) == -np.sign(g)), (g, step)  # against the gradient
    assert h1["train"]["n_masked"] == h0["train"]["n_masked"] == 0
    assert h1["train"]["loss"] < h0["train"]["loss"], (h0["train"]["loss"], h1["train"]["loss"])


def test_a_learning_rate_that_overflows_the_gains_is_refused_in_one_line(benign, tmp_path):
    with pytest.raises(ValueError, match=r"learning_rate must be < 709\.8 for adam, got 1e\+300"):
        make_optimizer("adam", learning_rate=1e300)
    for bad in (0.0, -1.0, float("inf"), float("nan"), True):
        with pytest.raises(ValueError, match="learning_rate must be a finite number > 0"):
            make_optimizer("sgd", learning_rate=bad)
    tr = starts(2, 0, benign)
    ck = tmp_path / "ck"
    with pytest.raises(ValueError, match=r"^step 0's update took delta\[\d\] to exp\(.*out of float64's range") as e:
        lb.tune(
            benign,
            tr,
            tr,
            T,
            settings=SETTINGS,
            optimizer=make_optimizer("sgd", learning_rate=1e300),
            steps=2,
            progress=False,
            checkpoint_dir=ck,
        )
    assert "\n" not in str(e.value) and "learning rate is too large" in str(e.value)
    assert not (ck / "checkpoint.npz").exists()  # no "final" gains of inf or 0 written
