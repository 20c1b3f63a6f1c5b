"""The loss terms of lbcs_jax.tune and their reductions (trusted, trajectory_loss_terms, batch_loss,
_summary, evaluate) on made-up trajectories.

Every expectation is computed here, independently of the code under test: the loss terms by a
plain trapezoid loop in numpy over made-up trajectories (the integrand, the window, the cells
whose both ends count), the margin barrier's soft maximum from its formula (and once from a
hand value, log(((4/3)^β + 8)/9)/β), reach and entry times read off the saved distances by the
docstring's rules (distances are exact binary fractions, so the comparisons at the thresholds
are exact). :func:`batch_loss` runs on made-up trajectories too: ``simulate_batchable`` is
replaced by a table lookup, so no ODE is solved and nothing is compiled. Each test's docstring
says first which wrong answer it catches.
"""

import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.sweep import wilson_interval
from lbcs_jax.tune import BatchLoss, LossWeights, batch_loss, trajectory_loss_terms, trusted

tune = sys.modules["lbcs_jax.tune"]  # the package re-exports a function of the same name
tune_loss = sys.modules["lbcs_jax.tune_loss"]
OUT = {name: i for i, name in enumerate(lb.OUTCOMES)}
N, T = 11, 5.0  # saved times 0, 0.5, ..., 5
TS = np.linspace(0.0, T, N)


@pytest.fixture(scope="module")
def p():
    """Scenario 1 with every limit distinct and r_τ = 0.75 (exact in binary, r² ≠ 2r, r³)."""
    q = lb.scenario(1).params
    lim = q.limits._replace(angle_max=jnp.asarray([0.7, 0.6, 1.3]), vel_max=jnp.asarray([1.0, 1.5, 0.8, 2.0, 1.2, 0.9]))
    return q._replace(limits=lim, target=q.target._replace(radius=jnp.asarray(0.75)))


def natural(n=N):
    return lb.Settings(formulation="natural", n_save=n)


def traj(p, xs, *, valid=None, outcome="converged", formulation="natural", final_distance=0.125, num_steps=77):
    """A Trajectory by hand (natural states xs (n, 12)); rows not reached are NaN, as simulate leaves them."""
    xs = np.asarray(xs, float)
    valid = np.ones(len(xs), bool) if valid is None else np.asarray(valid, bool)
    form = FORMULATIONS[formulation]
    ys = np.asarray(jax.vmap(form.to_internal, (0, None))(jnp.asarray(xs), p))
    f = {
        "ts": np.where(valid, np.linspace(0.0, T, len(xs)), np.nan),
        "xs": np.where(valid[:, None], xs, np.nan),
        "ys": np.where(valid[:, None], ys, np.nan),
        "L": np.zeros(len(xs)),
        "valid": valid,
        "outcome": np.int32(OUT[outcome]),
        "final_distance": np.float64(final_distance),
        "num_steps": np.int32(num_steps),
    }
    return lb.Trajectory(**{k: f.get(k, np.float64(np.nan)) for k in lb.Trajectory._fields})


def states(p, d, seed):
    """States at τ + (d, 0, 0) (so |e| = d exactly), with made-up angles and velocities inside D(L)."""
    rng = np.random.default_rng(seed)
    n = len(d)
    xs = np.zeros((n, 12))
    xs[:, :3] = np.asarray(p.target.tau)
    xs[:, 0] += d
    xs[:, 3:6] = rng.uniform(-0.6, 0.6, (n, 3)) * np.asarray(p.limits.angle_max)
    xs[:, 5] = 0.9  # ψ larger than every |φ|, |θ| (max_tilt reads φ, θ only)
    xs[:, 6:12] = rng.uniform(-0.7, 0.7, (n, 6)) * np.asarray(p.limits.vel_max)
    return xs


_closed_loop = jax.jit(jax.vmap(lb.paper.closed_loop, (0, None)))


def want_terms(p, xs, ok, *, floor2=0.0, beta=10.0, ref=None):
    """The five terms by a plain loop: trapezoid cells with both ends in ``ok``, dt = T/(n − 1)."""
    n = len(xs)
    dt = T / (n - 1)
    tau = np.asarray(p.target.tau)
    amax, vmax = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)
    rows = []
    accs = np.asarray(_closed_loop(jnp.asarray(xs), p))[:, 6:12]  # eqs. (23)–(28), natural coordinates
    for x, acc in zip(xs, accs, strict=True):
        e = x[:3] - tau
        rows.append([max(e @ e - floor2, 0.0), x[3] ** 2 + x[4] ** 2, acc @ acc, 0.0])
    f = np.array(rows)
    if ref is not None:
        f[:, 3] = np.sum((xs[:, :6] - ref[:, :6]) ** 2, axis=1)
    integ = np.zeros(4)
    for i in range(n - 1):
        if ok[i] and ok[i + 1]:
            integ += 0.5 * (f[i] + f[i + 1]) * dt
    integ /= T
    b = []
    for x, k in zip(xs, ok, strict=True):
        if k:
            b += [-math.log(1 - (x[3 + j] / amax[j]) ** 2) for j in range(3)]
            b += [-math.log(1 - (x[6 + j] / vmax[j]) ** 2) for j in range(6)]
    soft = math.log(sum(math.exp(beta * v) for v in b) / len(b)) / beta if b else -math.inf
    return np.array([integ[0], integ[1], soft, integ[2], integ[3]])


# ---- trusted, trajectory_loss_terms --------------------------------------------------------------


def test_trusted_is_exactly_converged_and_not_converged():
    # trusted 1–5
    """Catches trusted() trusting another label than converged and not_converged, or not both."""
    got = np.asarray(trusted(jnp.arange(len(lb.OUTCOMES))))
    np.testing.assert_array_equal(got, [name in ("converged", "not_converged") for name in lb.OUTCOMES])
    assert bool(trusted(OUT["not_converged"])) and not bool(trusted(OUT["max_steps"]))


@pytest.mark.parametrize(
    "case",
    ["whole run", "early stop, a window with a hole, floor, reference", "one row"],
)
def test_terms_against_a_plain_trapezoid_loop(p, case):
    """Catches a loss term other than the plain trapezoid and soft maximum: a wrong integrand, a cell with an untrusted
    end counted, the window, floor or reference ignored."""
    d = np.array([3.0, 2.5, 2.0, 1.5, 0.75, 0.5, 0.25, 0.125, 0.5, 1.0, 0.0625])
    xs = states(p, d, seed=1)
    valid, window, floor2, beta, ref = None, None, 0.0, 10.0, None
    if case.startswith("early"):
        valid = np.arange(N) < 9
        window = np.ones(N, bool)
        window[2] = False  # cells 1–2 and 2–3 drop out, row 2 leaves the soft maximum
        floor2, beta = 0.5625, 0.5  # |e|² − r² clipped at 0 from row 5 on
        ref = xs + 0.05 * np.arange(12)[None, :] - 0.3
    elif case == "one row":
        window = np.arange(N) == 0  # no cell: every integral 0; the soft max over one row's 9 barriers
        beta = 3.0
    tr = traj(p, xs, valid=valid)
    ok = tr.valid if window is None else tr.valid & window
    got = np.asarray(
        trajectory_loss_terms(
            tr,
            p,
            T,
            natural(),
            sharpness=beta,
            ref_xs=None if ref is None else jnp.asarray(ref),
            window=None if window is None else jnp.asarray(window),
            floor2=floor2,
        )
    )
    want = want_terms(p, xs, ok, floor2=floor2, beta=beta, ref=ref)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-300)
    if case == "one row":
        assert list(got[[0, 1, 3, 4]]) == [0.0, 0.0, 0.0, 0.0]


def test_terms_default_sharpness_is_ten_and_barrier_coordinates_agree(p):
    """Catches a default sharpness other than 10, or loss terms that differ in barrier coordinates."""
    d = np.array([1.0, 0.5, 0.25, 0.75, 2.0, 1.5, 0.5, 0.25, 0.125, 0.0625, 0.0])
    xs = states(p, d, seed=2)
    want = want_terms(p, xs, np.ones(N, bool), beta=10.0)
    got = np.asarray(trajectory_loss_terms(traj(p, xs), p, T, natural()))
    np.testing.assert_allclose(got, want, rtol=1e-11)
    bar = np.asarray(trajectory_loss_terms(traj(p, xs, formulation="barrier"), p, T, lb.Settings(n_save=N)))
    np.testing.assert_allclose(bar, want, rtol=1e-9)


@pytest.mark.parametrize("k", range(9))
def test_margin_term_of_half_a_bound_is_the_hand_value(p, k):
    # One coordinate at half its bound, all others 0: that barrier is −log(1 − 1/4) = log(4/3),
    # the other 8 are 0, so the soft max is log(((4/3)^β + 8)/9)/β at every saved time.
    """Catches a margin barrier against the wrong bound or normalisation, or a soft maximum with the wrong mean or β."""
    x = np.zeros(12)
    x[:3] = np.asarray(p.target.tau)
    bound = np.r_[np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)]
    x[3 + k] = 0.5 * bound[k]
    tr = traj(p, np.tile(x, (N, 1)))
    for beta in (0.5, 2.0):
        got = float(trajectory_loss_terms(tr, p, T, natural(), sharpness=beta)[2])
        assert got == pytest.approx(math.log(((4 / 3) ** beta + 8) / 9) / beta, rel=1e-13)


def test_terms_at_rest_on_the_target_are_zero_and_a_constant_state_gives_its_integrands(p):
    """Catches nonzero terms at rest on the target, or a constant state whose terms are not its integrands (a wrong 1/T
    or weight)."""
    x = np.zeros(12)
    x[:3] = np.asarray(p.target.tau)
    rest = np.asarray(trajectory_loss_terms(traj(p, np.tile(x, (N, 1))), p, T, natural()))
    assert rest[0] == rest[1] == rest[4] == 0.0 and abs(rest[2]) < 1e-15 and rest[3] < 1e-20
    x[:6] += [0.5, -0.25, 1.0, 0.25, -0.125, 0.5]
    got = np.asarray(trajectory_loss_terms(traj(p, np.tile(x, (N, 1))), p, T, natural()))
    assert got[0] == pytest.approx(0.25 + 0.0625 + 1.0, rel=1e-14)  # (1/T)∫ c dt = c
    assert got[1] == pytest.approx(0.0625 + 0.015625, rel=1e-14)


def test_a_state_on_a_bound_gives_a_large_finite_margin_term(p):
    # The barrier's argument is floored at 1e-300 (the module docstring: → ∞ at a bound; the terms
    # stay finite): a saved state with |φ| = φmax exactly has S1 = 0, barrier −log(1e-300) ≈ 690.8,
    # and at β = 1 the soft maximum over the 9 barriers is log((e^690.8 + 8)/9) ≈ 690.8 − log 9.
    """Catches an infinite (or wrongly floored) margin term for a state on a bound."""
    x = np.zeros(12)
    x[:3] = np.asarray(p.target.tau)
    x[3] = float(p.limits.angle_max[0])
    got = np.asarray(trajectory_loss_terms(traj(p, np.tile(x, (N, 1))), p, T, natural(), sharpness=1.0))
    assert np.isfinite(got[2]) and got[2] == pytest.approx(-math.log(1e-300) - math.log(9), rel=1e-12)


# ---- batch_loss on made-up trajectories ------------------------------------------------------------

PROFILES = {  # |e| at the 11 saved times; (outcome, number of saved rows reached)
    "A": ([3.0, 2.5, 2.0, 1.5, 0.75, 0.5, 0.25, 0.125, 0.0625, 0.05, 0.03125], "converged", N),
    "B": ([2.0, 1.5, 1.0, 0.625, 0.5, 0.5, 0.4375, 0.375, 0.375, 0.3125, 0.3125], "not_converged", N),
    "C": ([0.05, 0.046875, 0.03125, 0.03125, 0.015625, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "converged", N),
    "D": ([1.5, 1.0, 0.5, 0.25, 0.125, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1], "left_domain", 5),
    "E": ([1.25, 0.875, 0.75, 0.5, 0.25, 0.125, 0.0625, 0.0, 0.0, 0.0, 0.0], "max_steps", 7),
    "F": ([0.03125, 0.03125, 0.25, 0.375, 0.125, 0.046875, 0.03125, 0.0, 0.0, 0.0, 0.0], "not_converged", N),
    "G": ([2.0, 1.75, 1.5, 1.25, 1.0, 1.0, 0.875, 0.875, 0.8125, 0.8125, 0.8125], "not_converged", N),
    "H": ([3.0, 2.0, 1.5, 1.25, 1.0, 0.875, 0.75, 0.625, 0.5, 0.4375, 0.25], "converged", N),
}


def make_batch(p, names, seed=0):
    trajs, xs_all, oks = [], [], []
    for j, name in enumerate(names):
        d, outcome, n_valid = PROFILES[name]
        xs = states(p, np.asarray(d), seed=seed + 10 * j)
        valid = np.arange(N) < n_valid
        trajs.append(traj(p, xs, valid=valid, outcome=outcome, final_distance=0.5 + j, num_steps=100 + j))
        xs_all.append(xs)
        oks.append(valid)
    stacked = jax.tree.map(lambda *a: np.stack(a), *trajs)
    return stacked, np.stack(xs_all), np.stack(oks)


class FakeSimulate:
    """simulate_batchable replaced by a lookup of the made-up trajectory whose first state is x0."""

    def __init__(self, batch):
        self.batch = batch
        self.calls = []

    def __call__(self, x0, params, t0, t1, settings):
        self.calls.append((t0, t1, settings, params))
        i = jnp.argmin(jnp.sum((jnp.asarray(self.batch.xs[:, 0]) - x0) ** 2, axis=1))
        return jax.tree.map(lambda a: jnp.asarray(a)[i], self.batch)


def expected(p, names, xs, valid, w, reach_tol=0.05, ref=None):
    r = float(p.target.radius)
    rows = {k: [] for k in ("terms", "ok", "reach", "entry", "tilt")}
    for j, name in enumerate(names):
        _, outcome, _ = PROFILES[name]
        dist = np.where(valid[j], np.abs(xs[j, :, 0] - float(p.target.tau[0])), np.inf)
        inside = valid[j] & (dist <= r)
        entered = bool(inside.any())
        k_entry = int(np.argmax(inside)) if entered else N - 1
        windowed = w.to_entry > 0.5
        ok = outcome in ("converged", "not_converged") or (windowed and entered and outcome == "max_steps")
        win = np.arange(N) <= k_entry if windowed else np.ones(N, bool)
        t = want_terms(
            p,
            np.where(valid[j][:, None], xs[j], 0.0),
            valid[j] & win,
            floor2=r * r if windowed else 0.0,
            beta=w.sharpness,
            ref=None if ref is None else ref[j],
        )
        out = np.flatnonzero((dist > reach_tol) | ~valid[j])
        if not ok:
            reach = np.nan
        elif out.size == 0:
            reach = TS[0]
        elif out[-1] == N - 1:
            reach = np.nan
        else:
            reach = TS[out[-1] + 1]
        rows["terms"].append(t if ok else np.full(5, np.nan))
        rows["ok"].append(ok)
        rows["reach"].append(reach)
        rows["entry"].append(TS[k_entry] if ok and entered else np.nan)
        tilt = np.max(np.abs(xs[j, valid[j], 3:5])) if ok else np.nan
        rows["tilt"].append(tilt)
    out = {k: np.array(v) for k, v in rows.items()}
    wv = np.array([w.position, w.tilt, w.margin, w.effort, w.reference])
    out["per"] = np.array([t @ wv if k else np.nan for t, k in zip(out["terms"], out["ok"], strict=True)])
    out["loss"] = float(np.mean(out["per"][out["ok"]])) if out["ok"].any() else 0.0
    return out


W = LossWeights(position=0.7, tilt=1.3, margin=0.11, effort=0.013, sharpness=3.0, reference=0.4)


def run_batch(p, monkeypatch, names, w, groups=("delta",), reach_tol=None, ref=None, seed=0):
    # every batch has 7 samples: the same shapes, so eager jax compiles its small programs once
    assert len(names) == 7
    batch, xs, valid = make_batch(p, names, seed)
    fake = FakeSimulate(batch)
    monkeypatch.setattr(tune_loss, "simulate_batchable", fake)
    theta = tune.pack_gains(p, groups=groups) + 0.25
    kw = {} if reach_tol is None else {"reach_tol": reach_tol}
    r = batch_loss(
        theta,
        jnp.asarray(xs[:, 0]),
        p,
        T,
        settings=natural(),
        weights=w,
        ref_xs=None if ref is None else jnp.asarray(ref),
        **kw,
        **({} if groups == ("delta",) else {"groups": groups}),  # the default is ("delta",)
    )
    q = tune.unpack_gains(theta, p, groups=groups)  # the gains the samples ran with (the effort depends on them)
    want = expected(q, names, xs, valid, w, 0.05 if reach_tol is None else reach_tol, ref)
    return r, fake, theta, batch, want


def check(r, want, batch):
    np.testing.assert_array_equal(np.asarray(r.trusted), want["ok"])
    assert int(r.n_trusted) == int(want["ok"].sum())
    np.testing.assert_allclose(np.asarray(r.terms), want["terms"], rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(np.asarray(r.per_sample), want["per"], rtol=1e-10)
    assert float(r.loss) == pytest.approx(want["loss"], rel=1e-10, abs=0.0)
    np.testing.assert_array_equal(np.asarray(r.reach_time), want["reach"])
    np.testing.assert_array_equal(np.asarray(r.entry_time), want["entry"])
    np.testing.assert_array_equal(np.asarray(r.max_tilt), want["tilt"])
    np.testing.assert_array_equal(np.asarray(r.outcome), batch.outcome)
    np.testing.assert_array_equal(np.asarray(r.final_distance), batch.final_distance)
    np.testing.assert_array_equal(np.asarray(r.num_steps), batch.num_steps)


def test_batch_loss_terms_times_and_masked_mean_on_made_up_trajectories(p, monkeypatch):
    """Catches batch_loss terms, reach or entry times or masked mean off the hand values, or the simulator asked for the
    wrong horizon, settings or gains."""
    names = ["A", "B", "C", "D", "E", "F", "G"]
    rng = np.random.default_rng(5)
    ref = rng.normal(0.0, 0.5, (len(names), N, 12))
    r, fake, theta, batch, want = run_batch(p, monkeypatch, names, W, ref=ref)
    # the times the docstring defines, read off the profiles by hand
    np.testing.assert_array_equal(want["entry"], [2.0, 1.5, 0.0, np.nan, np.nan, 0.0, np.nan])
    np.testing.assert_array_equal(want["reach"], [4.5, np.nan, 0.0, np.nan, np.nan, 2.5, np.nan])
    check(r, want, batch)
    # what the simulator was asked: t0 = 0, the horizon, the settings, the gains exp(θ)
    t0, t1, s, q = fake.calls[-1]
    assert float(t0) == 0.0 and float(t1) == T and s == natural()
    np.testing.assert_allclose(np.asarray(q.gains.delta), np.exp(np.asarray(theta)), rtol=1e-15)
    np.testing.assert_array_equal(np.asarray(q.gains.xi), np.asarray(p.gains.xi))


def test_batch_loss_to_entry_window_floor_and_stall(p, monkeypatch):
    # to_entry = 1: terms up to the first saved time within r_τ (inclusive), |e|² − r² clipped,
    # a max_steps run that entered before it stalled is trusted; one that never entered keeps its
    # whole run in the window (and the floor).
    """Catches to_entry with the wrong window (the entry excluded, a run that never entered cut short), no floor, or a
    stall that entered left untrusted."""
    names = ["A", "E", "G", "D", "B", "C", "F"]
    r, _, _, batch, want = run_batch(p, monkeypatch, names, W._replace(to_entry=1.0, reference=0.0))
    np.testing.assert_array_equal(want["ok"], [True, True, True, False, True, True, True])
    np.testing.assert_array_equal(want["entry"], [2.0, 1.0, np.nan, np.nan, 1.5, 0.0, 0.0])
    check(r, want, batch)


def test_batch_loss_reach_tol_and_groups(p, monkeypatch):
    """Catches reach_tol ignored or made strict, or the gains of another group tuned."""
    names = ["B", "D", "A", "F", "C", "G", "H"]
    r, fake, theta, batch, want = run_batch(p, monkeypatch, names, W, groups=("xi",), reach_tol=0.375)
    assert want["reach"][0] == 3.5  # B: last |e| > 0.375 at 3.0 s (0.4375); 0.375 at 3.5 s is inside
    assert want["reach"][6] == 5.0  # H: only the last saved time is within 0.375: reached at T
    check(r, want, batch)
    q = fake.calls[-1][3]
    np.testing.assert_allclose(np.asarray(q.gains.xi), np.exp(np.asarray(theta)), rtol=1e-15)
    np.testing.assert_array_equal(np.asarray(q.gains.delta), np.asarray(p.gains.delta))


@pytest.mark.parametrize("names", [["D", "E", "D", "E", "A", "D", "E"], ["D", "E"] * 3 + ["D"]])
def test_batch_loss_mean_over_one_or_no_trusted_sample(p, monkeypatch, names):
    """Catches a mean over the wrong count with one trusted sample, or a loss other than 0 with none."""
    r, _, _, batch, want = run_batch(p, monkeypatch, names, W, seed=3)
    assert int(r.n_trusted) == names.count("A")
    if "A" not in names:
        assert float(r.loss) == 0.0
    check(r, want, batch)


# ---- _summary and evaluate -------------------------------------------------------------------------


def hand_batch(to_entry_stall=True):
    o = [OUT[k] for k in ("converged", "converged", "not_converged", "max_steps", "left_domain", "converged")]
    ok = np.array([True, True, True, to_entry_stall, False, True])
    nan = np.nan
    terms = np.array(
        [
            [1.0, 0.25, 0.5, 2.0, 0.0],
            [3.0, 0.0625, 1.5, 4.0, 0.5],
            [5.0, 1.0, 2.5, 6.0, 1.0],
            [7.0, 0.5625, 3.5, 8.0, 1.5] if to_entry_stall else [nan] * 5,
            [nan] * 5,
            [9.0, 0.09, 4.5, 10.0, 2.0],
        ]
    )
    return BatchLoss(
        loss=np.float64(12.5),
        per_sample=np.array([1.0, 2.0, 3.0, 4.0 if to_entry_stall else nan, nan, 6.0]),
        terms=terms,
        outcome=np.array(o, np.int32),
        trusted=ok,
        n_trusted=np.int64(ok.sum()),
        reach_time=np.array([4.0, 1.0, nan, nan, nan, 2.0]),
        entry_time=np.array([3.0, 0.5, 2.5, 1.0 if to_entry_stall else nan, nan, 0.0]),
        max_tilt=np.array([0.25, 0.5, 0.125, 0.75 if to_entry_stall else nan, nan, 0.375]),
        final_distance=np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
        num_steps=np.array([10, 20, 30, 40, 50, 60], np.int32),
    )


def test_summary_of_a_hand_batch():
    """Catches a summary number over the wrong samples (trusted, resolved, reached) or under another key."""
    s = tune.batch_summary(hand_batch())
    # 3 converged of the 4 resolved, as roa_summary counts (the trusted stall is not resolved; evaluate's
    # docstring says 'over the trusted samples', 5 here: the code is pinned, the mismatch reported)
    lo, hi = wilson_interval(3, 4)
    assert s["loss"] == 12.5 and s["n"] == 6 and s["n_trusted"] == 5 and s["n_masked"] == 1
    assert s["counts"] == {"converged": 3, "not_converged": 1, "max_steps": 1, "left_domain": 1}
    assert s["attracted"] == 3 and s["attracted_fraction"] == 0.75 and s["attracted_ci"] == [lo, hi]
    assert s["n_reached"] == 3 and s["reach_time_median"] == 2.0
    assert s["n_entered"] == 5 and s["entry_time_median"] == 1.0
    assert s["max_tilt_median"] == 0.375 and s["max_tilt_max"] == 0.75
    assert s["tilt_rms_median"] == pytest.approx(0.5, rel=1e-15)  # sqrt of 0.25 (median of 5: .0625..1)
    assert s["terms"] == pytest.approx(
        {
            "position": 5.0,
            "tilt": (0.25 + 0.0625 + 1.0 + 0.5625 + 0.09) / 5,
            "margin": 2.5,
            "effort": 6.0,
            "reference": 1.0,
        },
        rel=1e-15,
    )
    sm = s["samples"]
    assert set(sm) == {"loss", "outcome", "reach_time", "entry_time", "max_tilt", "num_steps"}
    np.testing.assert_array_equal(sm["loss"], [1.0, 2.0, 3.0, 4.0, np.nan, 6.0])
    assert sm["outcome"] == ["converged", "converged", "not_converged", "max_steps", "left_domain", "converged"]
    np.testing.assert_array_equal(sm["reach_time"], [4.0, 1.0, np.nan, np.nan, np.nan, 2.0])
    np.testing.assert_array_equal(sm["entry_time"], [3.0, 0.5, 2.5, 1.0, np.nan, 0.0])
    np.testing.assert_array_equal(sm["max_tilt"], [0.25, 0.5, 0.125, 0.75, np.nan, 0.375])
    assert sm["num_steps"] == [10, 20, 30, 40, 50, 60]


def test_summary_without_trusted_or_reached_samples():
    """Catches a summary reporting numbers (not None) where no sample is trusted or reached."""
    b = hand_batch(False)
    nan6 = np.full(6, np.nan)
    b = b._replace(
        trusted=np.zeros(6, bool),
        n_trusted=np.int64(0),
        terms=np.full((6, 5), np.nan),
        per_sample=nan6,
        reach_time=nan6,
        entry_time=nan6,
        max_tilt=nan6,
    )
    s = tune.batch_summary(b)
    assert s["loss"] is None and s["n_trusted"] == 0 and s["n_masked"] == 6
    for k in ("reach_time_median", "entry_time_median", "max_tilt_median", "max_tilt_max", "tilt_rms_median"):
        assert s[k] is None, k
    assert s["n_reached"] == 0 and s["n_entered"] == 0
    assert s["terms"] == dict.fromkeys(tune.TERMS)


def test_evaluate_passes_its_arguments_and_summarises(p, monkeypatch):
    """Catches evaluate passing the wrong θ, dtype, horizon, settings, weights, groups or reach_tol, other defaults, or
    a bad shape or t1 accepted."""
    seen = []

    def fake_eval(theta, x0s, params, t1, settings, weights, groups, reach_tol=0.05, ref_xs=None):
        seen.append((theta, x0s, params, t1, settings, weights, groups, reach_tol, ref_xs))
        return hand_batch()

    monkeypatch.setattr(tune_loss, "eval_batch", fake_eval)
    x0 = np.zeros((2, 12), np.float32)
    x0[:, :3] = np.asarray(p.target.tau)
    s = lb.Settings(n_save=21)
    out = tune.evaluate(p, x0, 3, settings=s, weights=W, reach_tol=0.2)
    theta, x0s, params, t1, settings, weights, groups, reach_tol, ref_xs = seen[0]
    np.testing.assert_array_equal(np.asarray(theta), np.log(np.asarray(p.gains.delta)))
    assert x0s.dtype == jnp.float64 and x0s.shape == (2, 12) and params is p
    assert t1 == 3.0 and type(t1) is float and settings == s and weights == W
    assert groups == ("delta",) and reach_tol == 0.2 and ref_xs is None
    assert out["counts"] == tune.batch_summary(hand_batch())["counts"]
    assert out["n_trusted"] == 5 and out["loss"] == 12.5
    tune.evaluate(p, x0, 3)
    assert seen[1][4] == tune.TUNE_SETTINGS and seen[1][5] == tune.DEFAULT_WEIGHTS and seen[1][7] == 0.05
    with pytest.raises(ValueError, match="shape"):
        tune.evaluate(p, x0[0], 3)
    with pytest.raises(ValueError, match="t1"):
        tune.evaluate(p, x0, 0.0)
