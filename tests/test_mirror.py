"""The mirror law of the lateral motion through a target crossing (lbcs_jax.mirror; docs/numerics.md,
section 2): checked on converged runs of both crossing solvers, and it must catch planted energy loss."""

import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.mirror import lateral_energies, mirror_check


def _one_metre_start(eps):
    """1 m below the target, u at its bound, 1 mm and −2 mm lateral offsets: one crossing at t = 1 s."""
    p = lb.scenario(1, eps=eps).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([1e-3, -2e-3, -1.0])
    x0[8] = 1.0 - 1e-13
    return p, x0


def test_lateral_energies_are_the_lateral_part_of_L_by_hand():
    """With l → 0 the arms are (e, e), so L = ½|e|² + |e|² + ½|vel|² + G·B (eqs. 7–21): the x part is
    1.5x² + ½v² + G·B − (G − ½x²)(B − γ1/D1 + γ1/D1(v = 0)), D1 = ½(vmax² − v²)."""
    p = lb.make_params(l=1e-12)  # l must be > 0; its terms are O(l) = 1e-12 here
    x = np.array([0.3, -0.2, 85.4, 0.01, -0.02, 0.03, 0.7, -0.4, 0.2, 0.1, 0.0, -0.1])
    e, vel = x[0:3] - np.asarray(p.target.tau), x[6:12]
    g1, g2 = np.asarray(p.gains.gamma)[:2]
    D = 0.5 * (np.asarray(p.limits.vel_max) ** 2 - vel**2)
    S = 0.5 * (np.asarray(p.limits.angle_max) ** 2 - x[3:6] ** 2)
    B = np.sum(np.asarray(p.gains.xi) / S) + np.sum(np.asarray(p.gains.gamma) / D)
    G = 0.5 * e @ e + float(p.gains.eps) ** 2
    hx = 1.5 * e[0] ** 2 + 0.5 * vel[0] ** 2 + G * B - (G - 0.5 * e[0] ** 2) * (B - g1 / D[0] + g1 / 0.5)
    hy = 1.5 * e[1] ** 2 + 0.5 * vel[1] ** 2 + G * B - (G - 0.5 * e[1] ** 2) * (B - g2 / D[1] + g2 / 0.5)
    got = np.asarray(lateral_energies(jnp.asarray(x), p))
    np.testing.assert_allclose(got, [hx, hy], rtol=1e-10)


@pytest.fixture(scope="module", params=["sundman_dp5", "sundman_dp8"])
def converged_crossing(request):
    """ε = 1e-3: the crossing is resolved (both pairs, rtol 1e-8 and 1e-10: energies within 2 % of the
    mirror; the lateral phase after it differs between them)."""
    p, x0 = _one_metre_start(1e-3)
    tr = lb.simulate(x0, p, 2.0, solver=request.param, rtol=1e-8, atol=1e-8, n_save=21, max_steps=5_000_000)
    return p, tr


def test_a_converged_crossing_keeps_the_mirror_law(converged_crossing):
    p, tr = converged_crossing
    assert tr.label == "not_converged"
    (check,) = mirror_check(tr, p)
    assert check.t_cross == pytest.approx(1.0, abs=1e-9) and check.kept, check
    assert check.g.size >= 5  # 0.2 … 0.9 s after the crossing: G from 0.02 to 0.4 m²
    assert np.all(np.abs(check.ratio - 1) < 0.05), check.ratio  # measured within 3 %
    assert np.all(check.floor > 0.99)  # δ1, δ2 ≤ 0.05 over < 2 s: the damping allows ≤ 1 % here


def test_mirror_law_catches_planted_energy_loss_and_gain(converged_crossing):
    p, tr = converged_crossing
    after = np.asarray(tr.ts) > 1.0
    for factor, axis in ((0.5, 0), (2.0, 1)):  # the lateral offset and speed after the crossing scaled
        xs = np.asarray(tr.xs).copy()
        xs[after, axis] *= factor
        xs[after, 6 + axis] *= factor
        (check,) = mirror_check(tr._replace(xs=jnp.asarray(xs)), p)
        assert not check.kept, (factor, check)
    # tiny lateral motion (as after a crossing a loose run has damped): the floor is e^(−2δΔt), not
    # 1 − δ vmax² Δt / E (< 0 here), so a loss to 0.3 of the energy is still caught
    xs = np.asarray(tr.xs).copy()
    xs[:, [0, 1, 6, 7]] *= 1e-4
    xs[np.ix_(after, [0, 1, 6, 7])] *= 0.55
    (check,) = mirror_check(tr._replace(xs=jnp.asarray(xs)), p)
    assert np.all(check.floor > 0.8) and not check.kept, check


def test_no_lateral_motion_is_kept_and_no_crossing_gives_no_check(converged_crossing):
    p, tr = converged_crossing
    xs = np.asarray(tr.xs).copy()
    xs[:, 0:2], xs[:, 6:8] = np.asarray(p.target.tau)[:2], 0.0  # no lateral offset or speed anywhere
    (check,) = mirror_check(tr._replace(xs=jnp.asarray(xs)), p)
    assert check.kept and np.all(check.ratio == 1.0), check
    before = np.asarray(tr.ts) < 0.95  # a run that stopped before the crossing
    assert mirror_check(tr._replace(valid=jnp.asarray(before)), p) == []


def test_reproduce_reports_the_mirror_law_per_crossing(converged_crossing):
    from types import SimpleNamespace

    from lbcs_jax.reproduce import _claims_markdown, lateral_mirror

    p, tr = converged_crossing
    xs = np.asarray(tr.xs).copy()
    xs[np.asarray(tr.ts) > 1.0, 0] *= 3.0  # planted: the x offset after the crossing tripled
    runs = [SimpleNamespace(traj=t, scenario=SimpleNamespace(params=p)) for t in (tr, tr._replace(xs=jnp.asarray(xs)))]
    (good,), (bad,) = (lateral_mirror(r) for r in runs)
    assert good["kept"] and not bad["kept"] and bad["ratio_max"] > 2.0
    assert good["t_cross_s"] == pytest.approx(1.0) and good["n_samples"] >= 5
    md = _claims_markdown({1: [], 2: []}, {}, {1: [good], 2: [bad]})
    assert "crossing at 1 s: lateral energy after/before" in md and "the mirror law is kept" in md
    assert "the mirror law is broken, so the lateral state after it is not a result of this run" in md
