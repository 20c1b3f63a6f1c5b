"""The mirror law of the lateral motion through a target crossing (lbcs_jax.mirror; docs/numerics.md,
section 2): checked on a converged run of each crossing solver; it must catch planted energy loss and
gain, refuse to judge an asymmetric passage, and its energies must be L's lateral part."""

import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.mirror import PREMISE_RTOL, lateral_energies, mirror_check


def _one_metre_start(eps):
    """1 m below the target, u at its bound, 1 mm and −2 mm lateral offsets: one crossing at t = 1 s."""
    p = lb.scenario(1, eps=eps).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([1e-3, -2e-3, -1.0])
    x0[8] = 1.0 - 1e-13
    return p, x0


def test_lateral_energies_are_the_lateral_part_of_L():
    """Term by term (no cancellation) = the definition L(x) − L(x with e_k = 0, vel_k = 0) computed
    with eq. (20) itself, at a state where that difference loses nothing; barrier = natural."""
    p = lb.scenario(1).params
    x = np.array([0.3, -0.2, 85.4, 0.01, -0.02, 0.03, 0.7, -0.4, 0.2, 0.1, 0.0, -0.1])
    L = lambda z: float(lb.paper.lyapunov(jnp.asarray(z), p))  # noqa: E731
    want = []
    for k in (0, 1):
        z = x.copy()
        z[k], z[6 + k] = float(p.target.tau[k]), 0.0
        want.append(L(x) - L(z))
    got_nat = np.asarray(lateral_energies(jnp.asarray(x), p, formulation="natural"))
    y = FORMULATIONS["barrier"].to_internal(jnp.asarray(x), p)
    got_bar = np.asarray(lateral_energies(y, p))
    np.testing.assert_allclose(got_nat, want, rtol=1e-10)
    np.testing.assert_allclose(got_bar, want, rtol=1e-10)


@pytest.fixture(scope="module", params=["sundman_dp5", "sundman_dp8"])
def converged_crossing(request):
    """ε = 1e-3: the crossing is resolved (both pairs, rtol 1e-8 and 1e-10: energies within 3 % of the
    mirror; the lateral phase after it differs between them)."""
    p, x0 = _one_metre_start(1e-3)
    tr = lb.simulate(
        x0, p, 2.0, solver=request.param, rtol=1e-8, atol=1e-8, n_save=21, max_steps=5_000_000, settings=lb.Settings()
    )
    return p, tr


def _planted(tr, scale_e, scale_eta, after_only=True):
    """The lateral offsets (and barrier velocities η) scaled, after the crossing (t > 1 s) or everywhere."""
    ys = np.asarray(tr.ys).copy()
    rows = np.asarray(tr.ts) > 1.0 if after_only else np.ones(len(ys), bool)
    ys[np.ix_(rows, [0, 1])] *= scale_e
    ys[np.ix_(rows, [6, 7])] *= scale_eta
    return tr._replace(ys=jnp.asarray(ys))


def test_a_converged_crossing_keeps_the_mirror_law(converged_crossing):
    p, tr = converged_crossing
    assert tr.label == "not_converged"
    (check,) = mirror_check(tr, p)
    assert check.applicable and check.kept and check.reason == "", check
    assert check.t_cross == pytest.approx(1.0, abs=1e-9)
    assert check.g.size == 8  # 0.2 … 0.9 s after the crossing: G from 0.02 to 0.4 m², none lost to rounding
    assert np.all(np.abs(check.ratio - 1) < 0.05), check.ratio  # measured within 3 %
    assert np.all(np.abs(check.c_ratio - 1) < 1e-3)  # D3/G symmetric (the invariant C)
    # the floor is the stated bound: Δt = 2(t − 1 s) between equal-G samples on this symmetric grid
    dt = 2 * (np.asarray(tr.ts)[np.asarray(tr.ts) > 1.05][: check.g.size] - 1.0)
    delta = np.asarray(p.gains.delta)[:2]
    assert np.all(check.floor <= 1.0) and np.all(check.floor >= np.exp(-2 * delta * dt[:, None]) - 1e-9)


def test_mirror_law_catches_planted_energy_loss_and_gain(converged_crossing):
    p, tr = converged_crossing
    (loss,) = mirror_check(_planted(tr, 0.5, 0.5), p)
    assert loss.applicable and not loss.kept and np.max(loss.ratio) < 0.5, loss
    (gain,) = mirror_check(_planted(tr, 1.5, 1.0), p)  # offsets only: stays inside D(L)
    assert gain.applicable and not gain.kept and np.max(gain.ratio) > 1.2, gain
    assert np.all(gain.ratio >= 0.8 * gain.floor)  # caught by the upper band, not the lower
    # tiny lateral motion (as after a crossing a loose run has damped it): the floor is e^(−2δΔt), not
    # 1 − δ vmax² Δt / E (< 0 here), so a loss to a quarter of the energy is still caught
    tiny = _planted(_planted(tr, 1e-3, 1e-3, after_only=False), 0.5, 0.5)
    (check,) = mirror_check(tiny, p, energy_atol=0.0)
    assert np.all(check.floor > 0.8) and not check.kept, check


def test_an_asymmetric_passage_or_missing_samples_is_not_judged(converged_crossing):
    p, tr = converged_crossing
    ys = np.asarray(tr.ys).copy()
    after = np.asarray(tr.ts) > 1.0
    ys[after, 8] -= 0.5 * np.log(1 + 3 * PREMISE_RTOL)  # η_u: D3 ∝ e^(−2η) up by 3 PREMISE_RTOL after
    (check,) = mirror_check(tr._replace(ys=jnp.asarray(ys)), p)
    assert not check.applicable and check.kept is None and "not symmetric" in check.reason, check
    coarse = tr._replace(valid=jnp.asarray(np.isin(np.arange(21), [0, 5, 9, 10, 11, 15, 20])))
    (check,) = mirror_check(coarse, p)  # one sample before in the G window
    assert not check.applicable and "fewer than 2 saved samples" in check.reason, check


def test_no_lateral_motion_is_kept_and_no_crossing_gives_no_check(converged_crossing):
    p, tr = converged_crossing
    ys = np.asarray(tr.ys).copy()
    ys[:, [0, 1, 6, 7]] = 0.0  # no lateral offset or speed anywhere
    (check,) = mirror_check(tr._replace(ys=jnp.asarray(ys)), p)
    assert check.kept and np.all(check.ratio == 1.0), check
    before = np.asarray(tr.ts) < 0.95  # a run that stopped before the crossing
    assert mirror_check(tr._replace(valid=jnp.asarray(before)), p) == []


def test_reproduce_reports_the_mirror_law_per_crossing(converged_crossing):
    from types import SimpleNamespace

    from lbcs_jax.reproduce import _claims_markdown, lateral_mirror

    p, tr = converged_crossing
    runs = [SimpleNamespace(traj=t, scenario=SimpleNamespace(params=p)) for t in (tr, _planted(tr, 3.0, 1.0))]
    (good,), (bad,) = (lateral_mirror(r) for r in runs)
    assert good["kept"] and not bad["kept"] and bad["ratio_x"][1] > 2.0 and bad["ratio_y"][1] > 2.0
    assert good["t_cross_s"] == pytest.approx(1.0) and good["n_samples"] == 8
    na = dict(good, applicable=False, kept=None, reason="the vertical passage is not symmetric: …")
    md = _claims_markdown({1: [], 2: []}, {}, {1: [good], 2: [bad, na]})
    assert "crossing at 1 s: lateral energy after/before x " in md and "the mirror law is kept" in md
    assert "the mirror law is broken, so the lateral state after it is not a result of this run" in md
    assert "does not apply or cannot be checked (the vertical passage is not symmetric" in md
