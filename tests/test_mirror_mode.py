"""The mirror model as a solver mode (``lateral="mirror"``; lbcs_jax.crossing with ``mirror_radius``,
docs/numerics.md section 2): through the Table 1 crossing in ≈ 2.7e5 steps with the vertical channel
of the 30-digit reduction, equal to an independent implementation of the model
(studies/mirror_crossing.py, segments in Python), L non-increasing with the part set aside, the model
declined where its premise fails, and the labels honest about where it took over."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.formulation import barrier_lyapunov
from lbcs_jax.mirror import Passages, lateral_energies, mirror_check
from lbcs_jax.simulate import CONVERGED, NOT_CONVERGED, UNRESOLVED, label_solution

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))


def _one_metre_start(offsets=(1e-3, -2e-3)):
    """Table 1 (ε = 1e-12), 1 m below the target with u at its bound: one crossing at t = 1 s."""
    p = lb.scenario(1).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([*offsets, -1.0])
    x0[8] = 1.0 - 1e-13
    return p, x0


@pytest.fixture(scope="module")
def modelled():
    p, x0 = _one_metre_start()
    return p, x0, lb.simulate(x0, p, 2.0, lateral="mirror", n_save=21, max_steps=2_000_000, settings=lb.Settings())


def test_the_mode_goes_through_the_crossing_with_the_reference_vertical_channel(modelled):
    from mp_reference import integrate_vertical

    p, _, tr = modelled
    assert tr.label == "not_converged" and int(tr.n_modelled) == 1
    assert float(tr.modelled_from) == pytest.approx(0.9, abs=1e-5)  # |e| = 0.1 m, 1 m/s
    assert int(tr.num_steps) < 400_000, int(tr.num_steps)  # measured 271 842; the full integration: ≈ 1e7
    ts, ys = np.asarray(tr.ts), np.asarray(tr.ys)
    assert np.asarray(tr.modelled).nonzero()[0].tolist() == [10, 11]  # t = 1.0, 1.1: inside the ball
    assert np.all(ys[10, [0, 1, 6, 7]] == 0.0)  # the lateral part set aside there
    out, _ = integrate_vertical(-1.0, 1.0 - 1e-13, lb.make_params(l=1e-12), [0.5, 1.5, 2.0], dps=30, order=20)
    for t, e, _, _ in out:
        i = int(np.argmin(np.abs(ts - t)))
        assert abs(ts[i] - t) < 1e-12 and abs(ys[i, 2] - float(e)) < 1e-8, (t, ys[i, 2] - float(e))


def test_L_is_nonincreasing_with_the_part_set_aside(modelled):
    """Inside the ball L adds the lateral part set aside at entry (t = 0.9000003 s, just after the saved
    0.9 s); without it L would drop by that part at the entry and rise by it at the exit (on this
    0.1 s grid the vertical dissipation, ≈ 900/s, hides that rise: the part itself is checked)."""
    p, _, tr = modelled
    L, ys = np.asarray(tr.L), jnp.asarray(tr.ys)
    assert float(tr.max_L_rise) == 0.0 and np.all(np.diff(L) <= 0), np.diff(L)
    raw = np.asarray(jax.vmap(barrier_lyapunov, (0, None))(ys, p))
    aside = L - raw
    assert np.all(np.abs(aside[[0, 9, 12, 20]]) < 1e-6) and aside[10] > 1.0
    # one part at both times inside: L − raw recovers it to the rounding of L (≈ 1e4 here)
    assert abs(aside[10] - aside[11]) < 1e-13 * np.max(np.abs(L)), (aside[10], aside[11], np.max(np.abs(L)))
    at_entry = float(np.sum(lateral_energies(ys[9], p)))  # 3e-7 s before the entry
    assert aside[10] == pytest.approx(at_entry, rel=0.02), (aside[10], at_entry)


def test_the_mode_keeps_the_mirror_law_and_equals_the_prototype(modelled):
    """Against studies/mirror_crossing.py (the same model as Python-level segments, its own entry rule):
    the vertical channel to rounding, the lateral energies after the crossing to 3 % (their entry points
    differ by 1e-4 s; measured 0.8 % and 1.0 %)."""
    import mirror_crossing

    p, x0, tr = modelled
    (check,) = mirror_check(tr, p)
    assert check.applicable and check.kept and np.all(np.abs(check.ratio - 1) < 0.03), check.ratio
    res = mirror_crossing.mirrored_run(p, mirror_crossing.FORM.to_internal(jnp.asarray(x0), p), 2.0, chunk=0.5)
    ts, ys = np.asarray(tr.ts), np.asarray(tr.ys)
    for t in (0.5, 1.5, 2.0):
        i, j = int(np.argmin(np.abs(ts - t))), int(np.argmin(np.abs(res["ts"] - t)))
        assert abs(ys[i, 2] - res["ys"][j, 2]) < 1e-12
        e_mode = np.asarray(lateral_energies(jnp.asarray(ys[i]), p))
        e_proto = np.asarray(lateral_energies(jnp.asarray(res["ys"][j]), p))
        np.testing.assert_allclose(e_mode, e_proto, rtol=0.03)


def test_the_mode_is_vmappable_and_batched_equals_looped():
    p, x0 = _one_metre_start()
    x0s = np.stack([x0, x0 + np.array([5e-4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])])
    s = lb.Settings(lateral="mirror", n_save=11, max_steps=2_000_000)
    batched = jax.jit(jax.vmap(lambda x: lb.simulate_batchable(x, p, 0.0, 1.5, s)))(jnp.asarray(x0s))
    for k in range(2):
        one = lb.simulate(x0s[k], p, 1.5, settings=s)
        assert int(batched.n_modelled[k]) == int(one.n_modelled) == 1
        # the lateral relay amplifies the rounding that vmap changes (0.7 % in η by t = 0.75 s): the
        # vertical channel and the lateral energies are what must agree
        np.testing.assert_allclose(np.asarray(batched.ys[k, :, 2]), np.asarray(one.ys[:, 2]), rtol=0, atol=1e-12)
        e_b = np.asarray(lateral_energies(batched.ys[k, -1], p))
        np.testing.assert_allclose(e_b, np.asarray(lateral_energies(one.ys[-1], p)), rtol=0.03)


def test_the_model_is_declined_where_its_premise_fails():
    """A slow, settling approach (the default gains) is integrated in full — bitwise the ``full`` run; an
    approach whose lateral swing reaches 0.3 × the distance is not modelled either, though its offset
    may be near zero as it enters."""
    p = lb.make_params()
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([0.0, 0.0, -0.5])
    full = lb.simulate(x0, p, 30.0, n_save=31, settings=lb.Settings())
    mode = lb.simulate(x0, p, 30.0, n_save=31, lateral="mirror", settings=lb.Settings())
    assert mode.label == full.label == "converged" and int(mode.n_modelled) == 0 and np.isnan(mode.modelled_from)
    np.testing.assert_array_equal(np.asarray(mode.ys), np.asarray(full.ys))
    p1, x1 = _one_metre_start((0.3, 0.0))
    off = lb.simulate(x1, p1, 2.0, n_save=21, lateral="mirror", max_steps=30_000, settings=lb.Settings())
    assert int(off.n_modelled) == 0


def _at_rest_at_target(p, n=5):
    ys = np.zeros((n, 12))
    ys[:, 2] = np.linspace(1e-3, 1e-4, n)  # approaching along z, at rest at the end
    return jnp.asarray(ys)


@pytest.mark.parametrize(
    "inside_end, asymmetric, want",
    [(False, False, CONVERGED), (True, False, UNRESOLVED), (False, True, UNRESOLVED)],
)
def test_labels_where_the_model_cannot_answer(inside_end, asymmetric, want):
    """``converged`` needs the lateral state to be the run's own: a run that ends inside a ball (lateral set
    aside), or one with a passage that broke the premise, is ``unresolved``; ``not_converged`` too after
    an asymmetric passage."""
    p = lb.scenario(1).params
    s = lb.Settings(lateral="mirror", n_save=5)
    ts = jnp.linspace(0.0, 1.0, 5)
    ys = _at_rest_at_target(p)
    rec = (jnp.zeros(5), jnp.zeros(5, bool), Passages(jnp.asarray(1), jnp.asarray(0.5), asymmetric, inside_end))
    args = (ts, ts, ys, ts[-1], ys[-1], jnp.asarray(0), (5, 5, 0), p, s)
    assert int(label_solution(*args).outcome) == CONVERGED  # without the model's record
    tr = label_solution(*args, mirrored=rec)
    assert int(tr.outcome) == want
    assert float(tr.modelled_from) == 0.5 and int(tr.n_modelled) == 1
    moving = ys.at[:, 8].set(0.5)  # u = 0.46 m/s throughout: not_converged
    tr = label_solution(ts, ts, moving, ts[-1], moving[-1], jnp.asarray(0), (5, 5, 0), p, s, mirrored=rec)
    assert int(tr.outcome) == (UNRESOLVED if asymmetric else NOT_CONVERGED)


def test_settings_refuse_the_mode_without_a_crossing_solver():
    with pytest.raises(ValueError, match="needs a crossing solver"):
        lb.Settings(lateral="mirror", solver="tsit5")
    with pytest.raises(ValueError, match="lateral must be one of"):
        lb.Settings(lateral="average")
    with pytest.raises(ValueError, match="not derived for the physical"):
        lb.Settings(lateral="mirror", formulation="physical")
    with pytest.raises(ValueError, match="mirror_radius"):
        lb.Settings(lateral="mirror", mirror_radius=0.0)


def test_cli_simulate_uses_the_mode_and_says_so(tmp_path, capsys):
    import json

    from lbcs_jax.cli import main

    assert main(["simulate", "--scenario", "1", "--t1", "86", "--n-save", "173", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["outcome"] == "not_converged" and s["n_modelled"] == 1 and 84.8 < s["modelled_from"] < 85.0
    assert s["settings"]["lateral"] == "mirror"
    assert "mirror model" in capsys.readouterr().out
    # a diffrax solver without --lateral gets the full lateral motion (the mode needs a crossing solver)
    out = tmp_path / "k"
    argv = ["simulate", "--scenario", "1", "--t1", "1", "--solver", "kvaerno5", "--n-save", "3", "--out", str(out)]
    assert main(argv) == 0
    assert json.loads((out / "summary.json").read_text())["settings"]["lateral"] == "full"


def test_sweep_answers_keep_the_model_apart():
    """``settled`` leaves a modelled sample unresolved unless the band decides it; the model's answers are
    counted in ``settled_if_mirror_law``, a key that only appears where some sample was modelled."""
    from lbcs_jax.sweep import SweepResult, question_answers

    def rows(**cols):
        n = len(cols["outcome"])
        base = {f: np.full(n, np.nan) for f in SweepResult._fields}
        base.update({k: np.asarray(v) for k, v in cols.items()})
        base["L_trusted_until"] = base["trusted_until"]
        base.setdefault("misses_target", np.zeros(n, bool))
        return SweepResult(**base)

    C, N = CONVERGED, NOT_CONVERGED
    common = dict(t_end=[10.0] * 4, trusted_until=[10.0, 5.0, 5.0, 5.0], settle_bound=[0.0, 0.0, 0.0, 11.0])
    res = rows(outcome=[C, C, N, N], modelled_from=[np.nan, 5.0, 5.0, 5.0], **common)
    q = question_answers(res, 10.0)
    yes, no = q["settled"]
    assert yes.tolist() == [True, False, False, False] and no.tolist() == [False, False, False, True]
    yes, no = q["settled_if_mirror_law"]
    assert yes.tolist() == [True, True, False, False] and no.tolist() == [False, False, True, True]
    assert q["cannot_settle"][1].tolist() == [True, False, False, False]
    plain = rows(outcome=[C, C, N, N], modelled_from=[np.nan] * 4, **common)
    assert "settled_if_mirror_law" not in question_answers(plain, 10.0)
    assert question_answers(plain, 10.0)["settled"][0].tolist() == [True, True, False, False]


def test_trusted_until_ends_where_the_model_takes_over(modelled):
    from lbcs_jax.sweep import trajectory_row

    p, _, tr = modelled
    s = lb.Settings(lateral="mirror", n_save=21)
    row = trajectory_row(tr, p, s)
    assert float(row.trusted_until) == pytest.approx(float(tr.modelled_from)) and float(row.modelled_from) < 1.0
    # the model's own "unresolved" (a run that ends inside a ball) is trusted up to the model too, and a
    # verification's up to the saved time before the partner parts (before the model here)
    mine = trajectory_row(tr._replace(outcome=jnp.asarray(UNRESOLVED, jnp.int32)), p, s)
    assert float(mine.trusted_until) == float(row.trusted_until) and float(mine.reach_time) < 0.9
    parted = tr._replace(
        outcome=jnp.asarray(UNRESOLVED, jnp.int32), parted_at=jnp.asarray(0.5), verify_max_diff=jnp.asarray(1e-3)
    )
    assert 0.5 < float(tr.modelled_from) and float(trajectory_row(parted, p, s).trusted_until) == pytest.approx(0.4)


def test_put_back_carries_exactly_the_part_set_aside(modelled):
    """The exit state carries the part of L set aside at entry, to rounding, although the state around it
    drifted inside the ball (here: tilted and slowed along z); the bare time-reversal image would not."""
    from lbcs_jax.formulation import FORMULATIONS
    from lbcs_jax.mirror import put_back, set_aside

    form = FORMULATIONS["barrier"]
    p, _, tr = modelled
    y = jnp.asarray(tr.ys)[9]  # 0.1 m out, lateral motion present
    y0, lateral, aside, _ = set_aside(y, 2, p, form)
    assert float(aside) > 1.0 and np.all(np.asarray(y0)[[0, 1, 6, 7]] == 0.0)
    drifted = y0.at[3:5].add(2e-3).at[8].add(-0.5)
    image = np.asarray(drifted + lateral * jnp.concatenate([jnp.ones(6), -jnp.ones(6)]))
    bare = float(form.lyapunov(jnp.asarray(image), p) - form.lyapunov(drifted, p))
    assert abs(bare / float(aside) - 1) > 1e-4, bare  # the drift changes the image's energy
    out, carried = put_back(drifted, lateral, aside, p, form)
    got = float(form.lyapunov(out, p) - form.lyapunov(drifted, p))
    assert bool(carried)
    assert got == pytest.approx(float(aside), rel=1e-9)
    sign = np.sign(np.asarray(out)[[0, 1, 6, 7]]) * np.sign(np.asarray(y)[[0, 1, 6, 7]])
    assert sign.tolist() == [1, 1, -1, -1]  # offsets kept, velocities reversed
    np.testing.assert_array_equal(np.asarray(put_back(drifted, lateral, 0.0, p, form)[0]), image)


def test_a_run_that_ends_inside_a_ball_says_so():
    """t1 inside the ball: the last saved state is the set-aside one (marked modelled); moving at the
    speed bound it is ``not_converged`` whatever the lateral state, so the label stands."""
    p, x0 = _one_metre_start()
    tr = lb.simulate(x0, p, 1.0, lateral="mirror", n_save=11, max_steps=2_000_000, settings=lb.Settings())
    assert int(tr.n_modelled) == 1 and bool(tr.modelled[-1]) and not bool(tr.modelled[-2])
    assert np.all(np.asarray(tr.ys)[-1, [0, 1, 6, 7]] == 0.0)
    assert tr.label == "not_converged"


def test_only_vertical_passages_are_modelled():
    """A passage along x at its speed bound (1 m out, offsets across it 1 mm, 2 mm) is not modelled: across
    it the vertical channel is overdamped (δ3 = 1000), outside the law's evidence."""
    p = lb.scenario(1).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([-1.0, 1e-3, -2e-3])
    x0[6] = 1.0 - 1e-13
    tr = lb.simulate(x0, p, 2.0, lateral="mirror", n_save=21, max_steps=30_000, settings=lb.Settings())
    assert int(tr.n_modelled) == 0


def test_roa_summary_keeps_modelled_samples_apart():
    from types import SimpleNamespace

    from lbcs_jax.sweep import roa_summary

    C, N = CONVERGED, NOT_CONVERGED
    res = SimpleNamespace(outcome=np.array([C, C, N, N]), modelled_from=np.array([np.nan, 3.0, np.nan, 4.0]))
    s = roa_summary(res)
    assert (s["n_resolved"], s["n_attracted"], s["roa_fraction"], s["n_modelled"]) == (2, 1, 0.5, 2)
    m = s["if_mirror_law"]
    assert (m["n_resolved"], m["n_attracted"], m["roa_fraction"]) == (4, 2, 0.5)
    plain = roa_summary(SimpleNamespace(outcome=np.array([C, C, N, N]), modelled_from=np.full(4, np.nan)))
    assert "if_mirror_law" not in plain and plain["n_resolved"] == 4


def test_scenario_1_over_300_s_agrees_across_solver_families_to_the_stated_spread(sc1):
    """Issue 19's verification on the full scenario: DP5 at the default rtol 1e-8 and DP8 at 1e-10 (another
    tableau and order, another step sequence, each with the model) agree on the vertical position to
    4e-12 m through the first crossing, up to the turn-around (≈ 167 s), and within 1e-2 m after it,
    where the spread is set by the lateral state put back, not by the tolerance (docs/numerics.md section
    5: 1.2e-4 m between these two, 5.4e-3 m to DP8 at 1e-11, so the bound is the measured spread's). It
    checks the integration of the modelled system, not the model, which both share."""
    runs = [
        lb.simulate(
            sc1.x0,
            sc1.params,
            300.0,
            n_save=301,
            solver=solver,
            rtol=rtol,
            atol=rtol / 100,
            lateral="mirror",
            max_steps=10**6,
            settings=lb.Settings(),
        )
        for solver, rtol in (("sundman_dp5", 1e-8), ("sundman_dp8", 1e-10))
    ]
    for tr in runs:
        assert tr.label == "not_converged" and int(tr.n_modelled) == 2, tr
        assert float(tr.modelled_from) == pytest.approx(84.9, abs=1e-3)
    ts = np.asarray(runs[0].ts)
    dz = np.abs(np.asarray(runs[0].xs)[:, 2] - np.asarray(runs[1].xs)[:, 2])
    assert np.max(dz[ts < 166.0]) < 1e-11, np.max(dz[ts < 166.0])
    assert np.max(dz) < 1e-2, np.max(dz)
    assert abs(float(runs[0].xs[-1, 2]) - 34.0304) < 0.01  # 50.97 m below the target at 300 s
