"""The reductions of lbcs_jax.sweep on made-up rows and trajectories: the Wilson interval against the roots
of its quadratic, roa_summary and the question answers and summary at their edges (thresholds hit exactly,
the 1e-9 relative horizon check), roa_radius with a made-up sweep whose boundary is known, the per-sample
reduction (_reduce) and the certificate columns of a row (_certified_rows: trusted_until, L_trusted_until,
the trap, settle, reach, closest-approach and rest times).

Every expectation is computed by hand (the documented rule, exact binary fractions), never by the code
under test; no integration. Each test's docstring says first which wrong answer it catches; where it names
mutants, ``mutmut show lbcs_jax.<name>`` shows that wrong answer as a patch.
"""

import math
import sys
import warnings
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.sweep import (
    SweepResult,
    _answer,
    question_answers,
    question_summary,
    roa_radius,
    roa_summary,
    wilson_interval,
)

sweep_mod = sys.modules["lbcs_jax.sweep"]  # the package re-exports a function named sweep

CONVERGED_IDX, NOT_CONVERGED_IDX = lb.OUTCOMES.index("converged"), lb.OUTCOMES.index("not_converged")
C, N, MS, LI, UN = (
    lb.OUTCOMES.index(k) for k in ("converged", "not_converged", "max_steps", "lyapunov_increase", "unresolved")
)


# ---- sweep: the Wilson interval -------------------------------------------------------------


def _wilson_by_roots(k, n, z):
    """The Wilson interval as the two roots p of (k/n − p)² = z²·p(1 − p)/n, by the quadratic formula."""
    ph = k / n
    a, b, c = 1 + z * z / n, -(2 * ph + z * z / n), ph * ph
    disc = math.sqrt(b * b - 4 * a * c)
    return (-b - disc) / (2 * a), (-b + disc) / (2 * a)


@pytest.mark.parametrize(("k", "n"), [(1, 1), (0, 1), (1, 2), (3, 7), (6, 7), (1, 1000), (999, 1000), (37, 50)])
def test_wilson_interval_is_the_pair_of_roots(k, n):
    """Catches a Wilson interval that is not the pair of roots of its quadratic (a wrong term or z, ends swapped), or
    misses 0 and 1 at k = 0, n.

    The 95 % interval against the quadratic's roots (mutants wilson_interval: the z default,
    `n == 1`, every term of centre and half, `centre ± half` swapped); 0 and 1 exactly at k = 0, n."""
    z = 1.959963984540054  # Φ⁻¹(0.975)
    assert z == pytest.approx(__import__("statistics").NormalDist().inv_cdf(0.975), rel=1e-15)
    lo, hi = wilson_interval(k, n)
    elo, ehi = _wilson_by_roots(k, n, z)
    assert lo == (0.0 if k == 0 else pytest.approx(elo, rel=1e-9, abs=1e-15))
    assert hi == (1.0 if k == n else pytest.approx(ehi, rel=1e-12))
    assert 0.0 <= lo < k / n < hi <= 1.0 or k in (0, n)


def test_wilson_interval_with_another_z():
    """Catches a Wilson interval that ignores z, or is not (0, 1) at n = 0.

    z = 1 (≈ 68 %) and z = 3 by the roots; n = 0 is (0, 1) for any z (mutants wilson_interval 4, 5)."""
    for z in (1.0, 3.0):
        for k, n in ((2, 5), (1, 3)):
            lo, hi = wilson_interval(k, n, z=z)
            elo, ehi = _wilson_by_roots(k, n, z)
            assert (lo, hi) == (pytest.approx(elo, rel=1e-12), pytest.approx(ehi, rel=1e-12))
    assert wilson_interval(0, 0) == (0.0, 1.0) and wilson_interval(0, 0, z=1.0) == (0.0, 1.0)
    assert wilson_interval(1, 1)[1] == 1.0 and wilson_interval(0, 1)[0] == 0.0


# ---- sweep: roa_summary, _answer, question_answers, question_summary ----------------------------


def test_roa_summary_counts_every_label_once(monkeypatch):
    """Catches roa_summary counts or fractions over the wrong samples, or its questions not asked at t1.

    Seven made-up outcomes; every key by hand; t1 passes res and t1 to question_summary
    (mutants roa_summary: counts, fractions, `if m`/`if n`, the questions branch)."""
    o = np.array([C, C, N, MS, LI, UN, C])
    res = SimpleNamespace(outcome=o)
    assert "questions" not in roa_summary(res)
    seen = []
    questions_mod = sys.modules["lbcs_jax.questions"]  # roa_summary lives there since the split of sweep.py
    monkeypatch.setattr(questions_mod, "question_summary", lambda r, t1: seen.append((r, t1)) or {"made": "up"})
    s = roa_summary(res, t1=12.5)
    assert seen == [(res, 12.5)]
    lo, hi = _wilson_by_roots(3, 4, 1.959963984540054)
    counts = dict.fromkeys(lb.OUTCOMES, 0)
    counts.update(converged=3, not_converged=1, max_steps=1, lyapunov_increase=1, unresolved=1)
    assert s == {
        "n": 7,
        "n_resolved": 4,
        "n_unresolved": 3,
        "n_attracted": 3,
        "roa_fraction": 0.75,
        "ci_low": pytest.approx(lo, rel=1e-12),
        "ci_high": pytest.approx(hi, rel=1e-12),
        "fraction_if_unresolved_fail": 3 / 7,
        "fraction_if_unresolved_succeed": 6 / 7,
        "counts": counts,
        "questions": {"made": "up"},
    }


def test_roa_summary_with_nothing_resolved_or_no_samples():
    """Catches roa_summary reporting a fraction (or dividing by zero) with nothing resolved or no samples.

    m = 0: no fraction, the interval (0, 1); n = 0: no fractions at all
    (mutants roa_summary 27, 28, 33, 34, 37, 38)."""
    s = roa_summary(SimpleNamespace(outcome=np.array([MS, LI])))
    assert (s["roa_fraction"], s["ci_low"], s["ci_high"]) == (None, 0.0, 1.0)
    assert (s["fraction_if_unresolved_fail"], s["fraction_if_unresolved_succeed"]) == (0.0, 1.0)
    e = roa_summary(SimpleNamespace(outcome=np.array([], int)))
    assert (e["n"], e["roa_fraction"], e["fraction_if_unresolved_fail"], e["fraction_if_unresolved_succeed"]) == (
        0,
        None,
        None,
        None,
    )
    assert sum(e["counts"].values()) == 0


def test_answer_counts_and_the_inconsistent_sample():
    """Catches a sample answered both yes and no counted as either, or without its RuntimeWarning.

    yes/no masks with one sample in both: it is unresolved, counted, with one RuntimeWarning naming
    the count and the question (mutants _answer)."""
    yes = [1, 1, 1, 0, 0, 0]
    no = [0, 1, 0, 1, 1, 0]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = _answer(yes, no, "reaches")
    assert [x.category for x in w] == [RuntimeWarning]
    assert str(w[0].message) == (
        "1 sample(s) answer 'reaches' both yes and no (an inaccurate integration against a certificate); "
        "counted as unresolved"
    )
    lo, hi = _wilson_by_roots(2, 4, 1.959963984540054)
    assert a == {
        "n_yes": 2,
        "n_no": 2,
        "n_unresolved": 2,
        "fraction": 0.5,
        "ci_low": pytest.approx(lo, rel=1e-12),
        "ci_high": pytest.approx(hi, rel=1e-12),
        "fraction_if_unresolved_no": 2 / 6,
        "fraction_if_unresolved_yes": 4 / 6,
        "n_inconsistent": 1,
    }
    # no overlap: no warning; two yes, one no, three unresolved
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = _answer([1, 0, 1, 0, 0, 0], [0, 1, 0, 0, 0, 0], "settled")
    assert (b["n_yes"], b["n_no"], b["n_unresolved"], b["n_inconsistent"]) == (2, 1, 3, 0)
    assert b["fraction"] == 2 / 3 and b["fraction_if_unresolved_yes"] == 5 / 6
    # nothing resolved; no samples
    c = _answer([0, 0], [0, 0], "x")
    assert (c["fraction"], c["ci_low"], c["ci_high"], c["fraction_if_unresolved_no"]) == (None, 0.0, 1.0, 0.0)
    assert c["fraction_if_unresolved_yes"] == 1.0
    d = _answer([], [], "x")
    assert (d["fraction"], d["fraction_if_unresolved_no"], d["fraction_if_unresolved_yes"]) == (None, None, None)


def _rows(**cols):
    n = len(cols["outcome"])
    base = {f: np.full(n, np.nan) for f in SweepResult._fields}
    base.update({k: np.asarray(v) for k, v in cols.items()})
    if "L_trusted_until" not in cols:  # L confirmed as long as the positions
        base["L_trusted_until"] = base["trusted_until"]
    return SweepResult(**base)


T1 = 10.0
# Every time exactly at its threshold (t1, trusted_until), hand-labelled; see the expectations below.
EDGES = dict(
    #              s0    s1   s2   s3              s4    s5    s6
    outcome=[C, MS, MS, N, N, MS, LI],
    t_end=[10.0, 2.0, 0.5, 10.0 + 0.5e-8, 10.0, 10.0, 3.0],
    trusted_until=[10.0, 2.0, 0.5, 10.0, 9.0, 10.0, 0.0],
    reach_time=[10.0, 2.0, np.nan, np.nan, np.nan, np.nan, np.nan],
    trapped_time=[10.0, 2.0, 1.0, np.nan, np.nan, np.nan, 0.0],
    settle_bound=[10.0, 0.0, 0.0, 10.5, 0.0, 0.0, 0.0],
    settle_bound_x0=[10.0, 0.0, 0.0, 10.5, 0.0, 0.0, 0.0],
    reach_bound=[10.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.5],
    misses_target=[False, False, False, True, True, True, False],
)


def test_question_answers_at_the_edges():
    """Catches a question answer wrong at its edge (exactly at t1 or trusted_until, a bound exactly t1, a stalled run
    counted as full).

    s0: reached, trapped exactly at t1, settle/reach bounds exactly t1 (not "cannot"); s1: reached and
    trapped exactly at trusted_until; s2: trapped after trusted_until (no); s3: finished 5e-9 s off t1
    (within the 1e-9 relative tolerance), misses over a full run, cannot settle; s4: trusted only to 9 s;
    s5: a stalled run trusted to t1 is still not "full" (not finished); s6: reach bound past t1 and
    trapped at x0 (mutants question_answers: `<=`/`<`, `>`/`>=`, `== 0`, `finished &`)."""
    a = question_answers(_rows(**EDGES), T1)
    expect = {
        "reaches": ([1, 1, 0, 0, 0, 0, 0], [0, 0, 0, 1, 0, 0, 1]),
        "certified_trapped": ([1, 1, 0, 0, 0, 0, 1], [0, 0, 0, 1, 0, 0, 0]),
        "settled": ([1, 0, 0, 0, 0, 0, 0], [0, 0, 0, 1, 1, 0, 0]),
        "cannot_settle": ([0, 0, 0, 1, 0, 0, 0], [1, 0, 0, 0, 0, 0, 0]),
    }
    assert list(a) == list(expect)
    for q, (y, n) in expect.items():
        np.testing.assert_array_equal(a[q][0], np.array(y, bool), err_msg=q)
        np.testing.assert_array_equal(a[q][1], np.array(n, bool), err_msg=q)
    # the same rows with misses_target as 0.0/1.0 (a table read back as floats): the same answers
    # (mutants question_answers 66, 68: the bool conversion dropped)
    floats = _rows(**{**EDGES, "misses_target": np.asarray(EDGES["misses_target"], float)})
    np.testing.assert_array_equal(question_answers(floats, T1)["reaches"][1], np.array(expect["reaches"][1], bool))


def test_question_answers_horizon_check_is_relative_1e_9():
    """Catches a horizon check looser than rtol 1e-9 (numpy's default tolerances), or applied to unfinished samples.

    A finished sample 1.5e-8 s off t1 = 10 s is another horizon (rtol 1e-9, atol 0: numpy's default
    tolerances would pass it); the message names its t_end; unfinished samples may end anywhere
    (mutants question_answers 17, 18, 28)."""
    res = _rows(**EDGES)
    off = res._replace(t_end=np.where(np.arange(7) == 4, 10.0 + 1.5e-8, res.t_end))
    with pytest.raises(ValueError, match=r"finished samples end at 10\.000000015\)"):
        question_answers(off, T1)
    two = off._replace(t_end=np.where(np.arange(7) == 3, 12.0, off.t_end))
    with pytest.raises(ValueError, match=r"^t1 = 10\.0 is not the sweep's horizon \(finished samples end at 12\.0\)$"):
        question_answers(two, T1)


def test_question_summary_at_the_edges():
    """Catches question_summary counts wrong at their edges, n_from_x0 counting settle_bound_x0 == t1, or t1 not a
    float.

    The counts of the edge batch, n_from_x0 (settle_bound_x0 > t1: exactly t1 is not), t1 as float
    (mutants question_summary)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        q = question_summary(_rows(**EDGES), 10)
    assert list(q) == ["reaches", "certified_trapped", "settled", "cannot_settle", "t1"]
    assert q["t1"] == 10.0 and isinstance(q["t1"], float)
    got = {k: (q[k]["n_yes"], q[k]["n_no"], q[k]["n_unresolved"]) for k in list(q)[:4]}
    assert got == {
        "reaches": (2, 2, 3),
        "certified_trapped": (3, 1, 3),
        "settled": (1, 2, 4),
        "cannot_settle": (1, 1, 5),
    }
    assert q["cannot_settle"]["n_from_x0"] == 1
    assert q["reaches"]["fraction"] == 0.5 and q["settled"]["fraction_if_unresolved_yes"] == 5 / 7
    # s0 reached at t1, and its reach bound made > t1: answered both ways; the warning names the question
    bad = _rows(**{**EDGES, "reach_bound": [10.5, 1.0, 1.0, 1.0, 1.0, 1.0, 10.5]})
    with pytest.warns(RuntimeWarning, match=r"^1 sample\(s\) answer 'reaches' both yes and no"):
        qb = question_summary(bad, T1)
    assert (qb["reaches"]["n_yes"], qb["reaches"]["n_inconsistent"]) == (1, 1)


# ---- sweep: roa_radius with a made-up sweep -----------------------------------------------------


def _fake_sweep(calls, tau, radius_of_ray, coords_idx, unresolved_below=0.0):
    """A sweep stand-in: sample i converged iff its radius ≤ radius_of_ray[i] (NaN: never resolved);
    records every call."""

    def fake(x0, params, t1, settings=None, chunk_size=None, progress=None, **kw):
        x0 = np.asarray(x0)
        off = x0[:, coords_idx] - tau[coords_idx]
        r = np.linalg.norm(off, axis=1)
        calls.append(
            dict(x0=x0, r=r, params=params, t1=t1, settings=settings, chunk_size=chunk_size, progress=progress, kw=kw)
        )
        R = np.asarray(radius_of_ray)
        o = np.where(r <= R, C, N)
        o = np.where(np.isnan(R) | (r < unresolved_below), MS, o)
        return SimpleNamespace(outcome=o)

    return fake


def test_roa_radius_calls_sweep_on_the_rays(monkeypatch):
    """Catches roa_radius sending sweep the wrong samples (another offset, other coordinates changed, rays split,
    progress on, other Settings) or evaluating another number of times.

    The samples sent to sweep: base + r·d̂ on the coords, the rest of base untouched, every ray in one
    chunk, progress off, the default Settings; 1 + 8 evaluations by default (mutants roa_radius 1, 3,
    4, 11–19, 34–57, 111, 132–137)."""
    p = lb.scenario(1).params
    tau = np.asarray(p.target.tau)
    base = np.concatenate([tau + [0.5, -0.25, 0.0], [0.1, -0.2, 0.3], [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]])
    dirs = np.array([[3.0, 4.0], [0.0, -2.0], [1.0, 1.0]])  # (x, z) components
    unit = dirs / np.hypot(dirs[:, 0], dirs[:, 1])[:, None]
    calls = []
    monkeypatch.setattr(sweep_mod, "sweep", _fake_sweep(calls, tau, [2.5, np.inf, np.nan], [0, 2]))
    out = roa_radius(base, p, ("x", "z"), dirs, r_max=4.0, t1=7.5)
    assert len(calls) == 9
    for c in calls:
        assert c["params"] is p and c["t1"] == 7.5 and c["chunk_size"] == 3 and c["progress"] is False
        assert c["kw"] == {} and c["settings"] == lb.Settings() and isinstance(c["settings"], lb.Settings)
        # the coordinates not swept are base's; the swept ones lie on the unit rays from the target
        np.testing.assert_array_equal(
            c["x0"][:, [1, 3, 4, 5, 6, 7, 8, 9, 10, 11]], np.tile(base[[1, 3, 4, 5, 6, 7, 8, 9, 10, 11]], (3, 1))
        )
        np.testing.assert_allclose((c["x0"][:, [0, 2]] - tau[[0, 2]]) / c["r"][:, None], unit, rtol=1e-12)
    # ray 0: 4 → 2 → 3 → 2.5 → 2.75 → 2.625 → 2.5625 → 2.53125 → 2.515625 (not attracted above 2.5)
    np.testing.assert_allclose(
        [c["r"][0] for c in calls], [4.0, 2.0, 3.0, 2.5, 2.75, 2.625, 2.5625, 2.53125, 2.515625], rtol=1e-12
    )
    np.testing.assert_allclose(out["directions"], unit, rtol=1e-15)
    np.testing.assert_allclose(out["low"], [2.5, 4.0, 0.0], rtol=1e-12)
    np.testing.assert_allclose(out["high"], [2.515625, np.inf, 4.0 / 256], rtol=1e-12)
    np.testing.assert_allclose(out["width"][[0, 2]], [0.015625, 4.0 / 256], rtol=1e-12)
    assert out["width"][1] == np.inf
    np.testing.assert_array_equal(out["n_unresolved"], [0, 0, 9])
    assert out["n_unresolved"].dtype.kind == "i"  # counts (mutants 31, 33: float zeros)
    assert set(out) == {"directions", "low", "high", "width", "n_unresolved"}
    # given settings are passed on as they are
    calls.clear()
    s = lb.Settings(rtol=1e-7)
    roa_radius(base, p, ("x", "z"), dirs, r_max=4.0, t1=7.5, settings=s, n_bisect=2)
    assert len(calls) == 3 and all(c["settings"] is s for c in calls)
    # float32 directions are normalised in float64 (mutants 7, 9: the dtype dropped)
    calls.clear()
    d32 = dirs.astype(np.float32) / np.float32(7)
    out = roa_radius(base, p, ("x", "z"), d32, r_max=4.0, t1=7.5, n_bisect=1)
    d64 = d32.astype(np.float64)
    assert out["directions"].dtype == np.float64
    np.testing.assert_allclose(out["directions"], d64 / np.hypot(d64[:, 0], d64[:, 1])[:, None], rtol=1e-15)


def test_roa_radius_evaluates_at_least_1e_12_and_stops_when_every_ray_is_attracted(monkeypatch):
    """Catches roa_radius evaluating radii below 1e-12, going on once every ray is attracted, or counting an unresolved
    evaluation for a ray already bracketed.

    A ray never attracted on a 1e-10 m scale: the bisection's radii below 1e-12 are evaluated at
    1e-12, the bracket still halves (mutant roa_radius 111); all rays attracted at r_max: one
    evaluation (mutant 88); an unresolved evaluation counts for an active ray only (mutants 68, 112–114)."""
    p = lb.scenario(1).params
    tau = np.asarray(p.target.tau)
    calls = []
    monkeypatch.setattr(sweep_mod, "sweep", _fake_sweep(calls, tau, [-1.0], [0, 1]))
    out = roa_radius(tau.tolist() + [0.0] * 9, p, ("x", "y"), [[1.0, 0.0]], r_max=1e-10, t1=1.0)
    r = [float(c["r"][0]) for c in calls]
    assert r[:7] == pytest.approx([1e-10 / 2**k for k in range(7)], rel=1e-12)
    assert r[7:] == pytest.approx([1e-12, 1e-12], rel=1e-9)  # 1e-10/128, 1e-10/256 < 1e-12
    assert out["high"][0] == pytest.approx(1e-10 / 256, rel=1e-12) and out["low"][0] == 0.0
    calls.clear()
    monkeypatch.setattr(sweep_mod, "sweep", _fake_sweep(calls, tau, [np.inf, np.inf], [0, 1]))
    out = roa_radius(tau.tolist() + [0.0] * 9, p, ("x", "y"), [[1.0, 0.0], [0.0, 1.0]], r_max=3.0, t1=1.0)
    assert len(calls) == 1 and list(out["low"]) == [3.0, 3.0] and list(out["high"]) == [np.inf, np.inf]
    # ray 0 attracted at r_max (inactive); ray 1 unresolved below 1 m, attracted up to 2 m
    calls.clear()
    monkeypatch.setattr(sweep_mod, "sweep", _fake_sweep(calls, tau, [np.inf, 2.0], [0, 1], unresolved_below=1.0))
    out = roa_radius(tau.tolist() + [0.0] * 9, p, ("x", "y"), [[1.0, 0.0], [0.0, 1.0]], r_max=8.0, t1=1.0, n_bisect=4)
    # ray 1: 8 (no) → 4 (no) → 2 (yes) → 3 (no) → 2.5 (no); never below 1 m: nothing unresolved
    assert [float(c["r"][1]) for c in calls] == [8.0, 4.0, 2.0, 3.0, 2.5]
    np.testing.assert_array_equal(out["n_unresolved"], [0, 0])
    assert list(out["low"]) == [8.0, 2.0] and list(out["high"]) == [np.inf, 2.5]
    calls.clear()
    monkeypatch.setattr(sweep_mod, "sweep", _fake_sweep(calls, tau, [np.inf, 2.0], [0, 1], unresolved_below=3.5))
    out = roa_radius(tau.tolist() + [0.0] * 9, p, ("x", "y"), [[1.0, 0.0], [0.0, 1.0]], r_max=8.0, t1=1.0, n_bisect=4)
    # ray 1 now unresolved at 2 (counted, not attracted) and at 1 and 0.5 after it: 3 of 5
    assert [float(c["r"][1]) for c in calls] == [8.0, 4.0, 2.0, 1.0, 0.5]
    np.testing.assert_array_equal(out["n_unresolved"], [0, 3])


# ---- sweep: the per-sample reduction (_reduce) and its certificate columns (_certified_rows) -----

from test_wrong_answers import make_traj, state  # noqa: E402

from lbcs_jax.certify import (  # noqa: E402
    dissipation_rate_bound,
    reach_time_bound,
    rest_level,
    settle_time_bound,
    settled_level,
    trap_level,
)

P1 = lb.scenario(1).params  # τ = (0, 0, 85), r_τ = 1, vmax = 1


def _reduce(tr, params, s):
    """trajectory_row (was _reduce) compiled as one program (as inside sweep): much faster here than op by op."""
    return jax.jit(lambda t, p: sweep_mod.trajectory_row(t, p, s))(tr, params)


def test_reduce_passes_the_run_columns_through_and_reads_the_edges():
    """Catches a row column not the run's own, |e| = r_τ counted outside, a rise of exactly the tolerance or an infinite
    L counted as an increase, or LT other than L0 for one saved state.

    outcome, final_distance, t_end, max_L_rise, num_steps, solver_result, parted_at come from the
    run; |e| = r_τ exactly is inside; a rise of L exactly at atol + rtol·|min| is not an increase;
    an infinite L is no rise; LT of a run with one saved state is L0 (mutants _reduce)."""
    s = lb.Settings(n_save=6, lyap_atol=2.0**-6, lyap_rtol=2.0**-4)
    ts = np.arange(6.0)
    xs = np.array([state(P1, e=(d, 0.0, 0.0)) for d in (4.0, 3.0, 1.0, 0.5, 0.25, 0.125)])
    # running minimum 4 from t = 1; threshold 1/64 + 4/16 = 0.265625
    L = np.array([8.0, 4.0, 4.265625, np.inf, 4.5, 3.0])
    tr = make_traj(P1, ts, xs, L=L, outcome=NOT_CONVERGED_IDX)._replace(
        final_distance=np.float64(0.375),
        t_end=np.float64(5.5),
        max_L_rise=np.float64(0.5),
        num_steps=np.int32(321),
        solver_result=np.int32(3),
        parted_at=np.float64(4.5),
    )
    r = _reduce(tr, P1, s)
    assert int(r.outcome) == NOT_CONVERGED_IDX
    assert (float(r.final_distance), float(r.t_end), float(r.max_L_rise)) == (0.375, 5.5, 0.5)
    assert (int(r.num_steps), int(r.solver_result), float(r.parted_at)) == (321, 3, 4.5)
    assert float(r.reach_time) == 2.0  # |e| = 1 = r_τ at t = 2
    assert int(r.n_L_increases) == 1  # only 4 → 4.5 (0.5 > 0.265625); not the equal rise, not inf
    assert r.n_L_increases.dtype == np.int32
    assert (float(r.L0), float(r.LT)) == (8.0, 3.0)
    one = make_traj(P1, ts[:3], xs[:3], valid=[True, False, False], L=[7.0, np.nan, np.nan])
    r1 = _reduce(one, P1, s)
    assert (float(r1.L0), float(r1.LT)) == (7.0, 7.0) and int(r1.n_L_increases) == 0
    assert np.isnan(float(r1.reach_time))
    np.testing.assert_array_equal(np.asarray(r1.max_angle_frac), 0.0)


def test_reduce_divides_by_the_bounds():
    """Catches max_vel_frac and max_angle_frac multiplied by the bounds instead of divided.

    max_vel_frac and max_angle_frac are fractions of bounds that are not 1 (mutants _reduce 63, 73:
    `·` for `/`; scenario 1 has vmax = 1)."""
    vmax = np.array([2.0, 0.5, 1.5, 0.8, 1.25, 4.0])
    amax = np.array([0.5, 0.25, 1.0])
    p = lb.make_params(vel_max=tuple(vmax), angle_max=tuple(amax))
    vel = np.array([1.0, -0.25, 0.75, 0.4, -0.625, 2.0])  # half of each bound
    ang = np.array([0.125, -0.125, 0.25])  # ¼, ½, ¼
    xs = np.array([state(p, e=(1.0, 0.0, 0.0), ang=ang * k, vel=vel * k) for k in (0.5, 1.0)])
    r = _reduce(make_traj(p, [0.0, 1.0], xs, L=[2.0, 1.0]), p, lb.Settings(n_save=2))
    np.testing.assert_allclose(np.asarray(r.max_vel_frac), 0.5, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(r.max_angle_frac), [0.25, 0.5, 0.25], rtol=1e-15)


def test_reduce_in_natural_coordinates_uses_that_formulation():
    """Catches a row reduction that reads a natural-coordinate run as barrier coordinates.

    Settings(formulation="natural"): the internal state is the natural one (mutants _reduce: the
    formulation looked up)."""
    s = lb.Settings(n_save=3, formulation="natural", solver="tsit5")
    ts = np.arange(3.0)
    amax = np.asarray(P1.limits.angle_max)
    xs = np.array([state(P1, e=(2.0 - k, 0.0, 0.0), ang=(0.5 * amax[0], 0.0, 0.0)) for k in range(3)])
    tr = make_traj(P1, ts, xs, L=[3.0, 2.0, 1.0], formulation="natural")
    r = _reduce(tr, P1, s)
    assert float(r.reach_time) == 1.0
    np.testing.assert_allclose(
        np.asarray(r.min_S), 0.5 * (amax**2 - np.array([0.25 * amax[0] ** 2, 0.0, 0.0])), rtol=1e-14
    )


def _cert_traj(ts, outcome, parted_at=np.nan, t_end=None, x0=None, L_parted_at=None, verified=False):
    ts = np.asarray(ts, float)
    xs = np.tile(state(P1), (len(ts), 1))
    if x0 is not None:
        xs[0] = x0
        xs[1] = state(P1)  # another state: only xs[0] gives the reach bound
    return SimpleNamespace(
        ts=jnp.asarray(ts),
        outcome=jnp.int32(outcome),
        parted_at=jnp.float64(parted_at),
        L_parted_at=jnp.float64(parted_at if L_parted_at is None else L_parted_at),
        t_end=jnp.float64(ts[-1] if t_end is None else t_end),
        xs=jnp.asarray(xs),
        modelled_from=jnp.float64(np.nan),  # no mirror model (tests/test_mirror_mode.py has it)
        verify_max_diff=jnp.float64(1e-3 if verified else np.nan),
    )


def _cert(traj, L, dist, s=None, valid=None):
    s = s or lb.Settings()
    L = jnp.asarray(L, float)
    v = jnp.ones(L.shape, bool) if valid is None else jnp.asarray(valid, bool)
    out = sweep_mod._certified_rows(traj, P1, s, L, v, jnp.asarray(dist, float))
    return {k: np.asarray(x) for k, x in out.items()}


S_TOL = lb.Settings(speed_tol=0.02, rate_tol=0.03, angle_tol_frac=0.25)


def test_certified_rows_by_hand():
    """Catches a certificate column of a row (trusted_until, trapped_time, settle_bound, closest_bound, misses_target,
    reach_bound) read over untrusted samples or by another formula.

    A converged run parted from its partner at t = 5 (trusted to 4 s, the sample at 5 s is not):
    trusted_until, trapped_time (the first trusted L with L + slack ≤ the trap level), settle_bound
    (the band restarted at every trusted saved time above L_Σ), closest_bound (½(d_k + d_{k+1} −
    |vmax|Δt) over trusted cells, and d_0), misses_target, reach_bound from x0 (mutants _certified_rows)."""
    s = S_TOL._replace(verify_L_rtol=S_TOL.lyap_rtol)  # a verified row's slack, here the lyap_* one
    T = float(trap_level(P1.target.radius, P1))
    ls = float(settled_level(P1, speed_tol=0.02, rate_tol=0.03, angle_tol_frac=0.25))
    R = float(dissipation_rate_bound(P1))
    assert T < ls < 2 * T and np.isfinite(ls)  # ≈ 333.9 < 347.4; R ≈ 1008 /s
    slack = lambda x: s.lyap_atol + s.lyap_rtol * abs(x)  # noqa: E731
    L = np.array(
        [
            ls + 0.5 * R,  # x0: the band alone rules out ≈ 0.5 s
            ls + 0.4 * R,  # restarted at 1 s: ≈ 1.4 s, the largest
            T - 0.5 * slack(T),  # below the trap level by less than the slack: not trapped
            T - 3 * slack(T),  # trapped at 3 s
            0.5 * T,
            1e6,  # not trusted (after parted_at)
        ]
    )
    dist = np.array([10.0, 6.0, 1.5, 1.2, 0.9, 0.1])
    x0 = state(P1, e=(12.0, -5.0, 3.0))
    tr = _cert_traj(np.arange(6.0), CONVERGED_IDX, parted_at=5.0, x0=x0)
    out = _cert(tr, L, dist, s)
    assert float(out["trusted_until"]) == 4.0 == float(out["L_trusted_until"])
    assert float(out["trapped_time"]) == 3.0
    # restarts: t_k + (L_k − slack_k − L_Σ)/R over trusted k with L_k − slack_k > L_Σ (k = 0, 1)
    restart = [k + (L[k] - slack(L[k]) - ls) / R for k in range(2)]
    bound0 = float(settle_time_bound(L[0], P1, speed_tol=0.02, rate_tol=0.03, angle_tol_frac=0.25))
    assert restart[1] > bound0 > restart[0]  # the restart at 1 s decides, not x0 alone
    assert float(out["settle_bound"]) == pytest.approx(restart[1], rel=1e-12)
    assert float(out["settle_bound_x0"]) == bound0
    sq3 = math.sqrt(3.0)
    lows = [0.5 * (a + b - sq3) for a, b in zip(dist[:4], dist[1:5], strict=True)]  # not the cell 4–5
    assert float(out["closest_bound"]) == pytest.approx(min(lows), rel=1e-12)
    assert not bool(out["misses_target"])
    assert float(out["reach_bound"]) == pytest.approx(float(reach_time_bound(x0, P1)), rel=1e-15)
    assert float(out["reach_bound"]) == pytest.approx(11.0, rel=1e-12)  # x: (12 − r_τ)/vmax
    # the same run not parted: trusted to t_end = 5, the sample at 5 s counts everywhere
    out = _cert(_cert_traj(np.arange(6.0), CONVERGED_IDX, x0=x0), L, dist, s)
    assert float(out["trusted_until"]) == 5.0
    assert float(out["settle_bound"]) == pytest.approx(5 + (1e6 - slack(1e6) - ls) / R, rel=1e-12)
    assert float(out["closest_bound"]) == pytest.approx(0.5 * (0.9 + 0.1 - sq3), rel=1e-12)
    # parted after t_end: trusted to t_end
    assert float(_cert(_cert_traj(np.arange(6.0), CONVERGED_IDX, parted_at=9.0), L, dist, s)["trusted_until"]) == 5.0


def test_certified_rows_far_away_and_at_the_trap_level():
    """Catches closest_bound that skips d_0, and L(x0) exactly at the trap level not trapped at 0.

    Every distance large: closest_bound is d_0 when d_0 is the smallest, and misses_target; L(x0)
    exactly at the trap level is trapped at 0 (mutants _certified_rows: min with dist[0], `>`, `<=`)."""
    T = float(trap_level(P1.target.radius, P1))
    tr = _cert_traj(np.arange(3.0), NOT_CONVERGED_IDX)
    out = _cert(tr, [T + 10.0, T + 5.0, T + 1.0], [2.0, 50.0, 50.0])
    assert float(out["closest_bound"]) == 2.0 and bool(out["misses_target"])
    assert np.isnan(float(out["trapped_time"]))
    assert float(out["trusted_until"]) == 2.0 and float(out["settle_bound"]) == 0.0  # L < L_Σ throughout
    # saved every 2 s: the centre may move |vmax|·2 between them (mutant _certified_rows 128: ÷ Δt)
    out = _cert(_cert_traj([0.0, 2.0, 4.0], NOT_CONVERGED_IDX), [T + 10.0, T + 5.0, T + 1.0], [10.0, 6.0, 5.0])
    assert float(out["closest_bound"]) == pytest.approx(0.5 * (6.0 + 5.0 - 2 * math.sqrt(3.0)), rel=1e-12)
    out = _cert(tr, [T, T + 5.0, T + 1.0], [1.0, 50.0, 50.0])
    assert float(out["trapped_time"]) == 0.0
    assert float(out["closest_bound"]) == 1.0 and not bool(out["misses_target"])  # 1 = r_τ is not a miss


def _at_slack(target, sign, s):
    """A float y with y + sign·(lyap_atol + lyap_rtol·|y|) == target exactly (searched ulp by ulp)."""
    guess = (target - sign * s.lyap_atol) / (1 + sign * s.lyap_rtol)
    hits = [
        y
        for y in (guess + i * math.ulp(guess) for i in range(-60, 61))
        if y + sign * (s.lyap_atol + s.lyap_rtol * abs(y)) == target
    ]
    assert hits
    return hits[0]


def test_certified_rows_at_exactly_the_slack():
    """Catches "<" for "<=" at the trap level and ">=" for ">" at L_Σ, with L exactly one slack away.

    L + slack == trap level is trapped ("≤"); L − slack == L_Σ rules nothing out (">"), a hair
    above it does (mutants _certified_rows 41, 97, 98)."""
    s = S_TOL
    T = float(trap_level(P1.target.radius, P1))
    ls = float(settled_level(P1, speed_tol=0.02, rate_tol=0.03, angle_tol_frac=0.25))
    R = float(dissipation_rate_bound(P1))
    tr = _cert_traj(np.arange(3.0), CONVERGED_IDX)
    edge = _at_slack(ls, -1.0, s)
    mid = 0.5 * (T + ls)  # L(x0): not trapped, and below L_Σ
    out = _cert(tr, [mid, edge, _at_slack(T, 1.0, s)], [3.0, 2.0, 0.5], s)
    assert float(out["trapped_time"]) == 2.0
    assert float(out["settle_bound"]) == 0.0  # L(x0) < L_Σ, and the restart at 1 s starts at L_Σ itself
    up = np.nextafter(np.nextafter(edge, np.inf), np.inf)
    out = _cert(tr, [mid, up, 0.5 * T], [3.0, 2.0, 0.5], s)
    assert float(out["settle_bound"]) == pytest.approx(
        1.0 + (up - (s.lyap_atol + s.lyap_rtol * up) - ls) / R, abs=1e-15
    )
    assert 1.0 <= float(out["settle_bound"]) < 1.0 + 1e-15


@pytest.mark.parametrize("label", ["max_steps", "lyapunov_increase", "unresolved", "nonfinite"])
def test_certified_rows_trust_only_the_integrity_labels(label):
    """Catches a failure label other than max_steps and unresolved trusted past x0, or x0 trusted with a non-finite L.

    max_steps and unresolved (a verification's or the mirror model's: the run's own checks passed)
    are trusted to t_end; any other failure label is trusted nowhere: trusted_until 0, only x0 (t = 0)
    is trusted, nothing when L(x0) is not finite (mutants _certified_rows: trusted_label)."""
    T = float(trap_level(P1.target.radius, P1))
    tr = _cert_traj(np.arange(3.0), lb.OUTCOMES.index(label))
    L = [T + 1.0, T - 1.0, T - 2.0]
    out = _cert(tr, L, [3.0, 2.0, 0.5])
    if label in ("max_steps", "unresolved"):
        assert float(out["trusted_until"]) == 2.0 and float(out["trapped_time"]) == 1.0
        assert float(out["closest_bound"]) == pytest.approx(0.5 * (2.0 + 0.5 - math.sqrt(3.0)), rel=1e-12)
    else:
        assert float(out["trusted_until"]) == 0.0 and np.isnan(float(out["trapped_time"]))
        assert float(out["closest_bound"]) == 3.0  # d_0 only
        nothing = _cert(tr, [np.nan, T - 1.0, T - 2.0], [3.0, 2.0, 0.5])
        assert np.isnan(float(nothing["closest_bound"])) and not bool(nothing["misses_target"])
        invalid = _cert(tr, L, [3.0, 2.0, 0.5], valid=[False, True, True])
        assert np.isnan(float(invalid["closest_bound"]))


def test_certified_rows_of_a_verification_unresolved_run_end_at_the_parting():
    """Catches a verification-unresolved run trusted at or past the saved time of its parting.

    A run a verification labelled unresolved is trusted up to the saved time before its parted_at
    (row schema 7; the saved time of the parting is not), so a trap (or an arrival) before the parting
    is an answer and one at or after it is not."""
    T = float(trap_level(P1.target.radius, P1))
    L = [T + 3.0, T + 2.0, T - 1.0, T - 2.0, T - 3.0, T - 4.0]
    dist = [3.0, 2.0, 0.5, 0.4, 0.3, 0.2]
    before = _cert(_cert_traj(np.arange(6.0), lb.OUTCOMES.index("unresolved"), parted_at=4.0), L, dist)
    assert float(before["trusted_until"]) == 3.0 and float(before["trapped_time"]) == 2.0
    at = _cert(_cert_traj(np.arange(6.0), lb.OUTCOMES.index("unresolved"), parted_at=2.0), L, dist)
    assert float(at["trusted_until"]) == 1.0 and np.isnan(float(at["trapped_time"]))
    # between saved times: the last saved time before it
    mid = _cert(_cert_traj(np.arange(6.0), lb.OUTCOMES.index("unresolved"), parted_at=2.5), L, dist)
    assert float(mid["trusted_until"]) == 2.0 and float(mid["trapped_time"]) == 2.0


def test_certified_rows_read_L_up_to_where_L_parts():
    """Catches the trap and band read only up to where the positions part (not L), or a verified run's L not widened by
    verify_L_rtol.

    The positions part at 1.5 s but L is confirmed to 4 s: trusted_until 1 (reach, closest_bound),
    L_trusted_until 3 (trap, band); L confirmed to the end: the trap at 5 s counts; a verified run's L
    is widened by verify_L_rtol (row schema 7)."""
    s = S_TOL
    T = float(trap_level(P1.target.radius, P1))
    ls = float(settled_level(P1, speed_tol=0.02, rate_tol=0.03, angle_tol_frac=0.25))
    R = float(dissipation_rate_bound(P1))
    L = [ls + 3.0 * R, ls + 2.5 * R, ls + 1.0 * R, ls + 0.5 * R, T + 1.0, T - 1.0]
    dist = [9.0, 8.0, 7.0, 6.0, 5.0, 0.5]
    unres = lb.OUTCOMES.index("unresolved")
    out = _cert(_cert_traj(np.arange(6.0), unres, parted_at=1.5, L_parted_at=4.0, verified=True), L, dist, s)
    assert float(out["trusted_until"]) == 1.0 and float(out["L_trusted_until"]) == 3.0
    assert float(out["closest_bound"]) == pytest.approx(0.5 * (9.0 + 8.0 - math.sqrt(3.0)), rel=1e-12)
    # verified: L widened by the partner's tolerance verify_L_rtol (1e-3), wider than lyap_rtol (1e-6)
    slack = s.lyap_atol + s.verify_L_rtol * L[3]
    assert s.verify_L_rtol > s.lyap_rtol
    assert float(out["settle_bound"]) == pytest.approx(3.0 + (L[3] - slack - ls) / R, rel=1e-12)  # 3.5 s
    assert np.isnan(float(out["trapped_time"]))
    full = _cert(_cert_traj(np.arange(6.0), unres, parted_at=1.5, L_parted_at=np.nan, verified=True), L, dist, s)
    assert float(full["L_trusted_until"]) == 5.0 and float(full["trapped_time"]) == 5.0
    assert float(full["trusted_until"]) == 1.0
    # T − 1 is trapped with either slack; T − 0.5·(the verified slack) only without verification
    L_edge = [*L[:5], T - 0.5 * (s.lyap_atol + s.verify_L_rtol * T)]
    plain = _cert(_cert_traj(np.arange(6.0), C), L_edge, dist, s)
    assert float(plain["trapped_time"]) == 5.0
    checked = _cert(_cert_traj(np.arange(6.0), C, parted_at=np.nan, verified=True), L_edge, dist, s)
    assert np.isnan(float(checked["trapped_time"]))
    # L parting before the positions: the trap and band stop there, the positions do not
    early = _cert(_cert_traj(np.arange(6.0), unres, parted_at=4.5, L_parted_at=0.5, verified=True), L, dist, s)
    assert float(early["L_trusted_until"]) == 0.0 and float(early["trusted_until"]) == 4.0
    assert float(early["settle_bound"]) == pytest.approx(float(early["settle_bound_x0"]), rel=1e-15)
    # a parting at the first saved time leaves x0 alone (0), not -inf
    zero = _cert(_cert_traj(np.arange(6.0), unres, parted_at=4.5, L_parted_at=0.0, verified=True), L, dist, s)
    assert float(zero["L_trusted_until"]) == 0.0


def test_certified_trapped_reads_L_trusted_until():
    """Catches the trap question answered from trusted_until instead of L_trusted_until.

    The trap question reads L_trusted_until, not trusted_until (row schema 7): s0 trapped at 6 s with
    the positions trusted to 2 s only (yes); s1 L confirmed to t1, never trapped: "no" (a verification's
    unresolved ends at t1); s2 the same with L confirmed to 9 s only (unresolved); s3 a stall whose L
    would be trusted to t1 is not "no" (it did not end at t1); s4 trapped after L parts (unresolved)."""
    rows = _rows(
        outcome=[UN, UN, UN, MS, UN],
        t_end=[10.0, 10.0, 10.0, 10.0, 10.0],
        trusted_until=[2.0, 2.0, 2.0, 10.0, 2.0],
        L_trusted_until=[10.0, 10.0, 9.0, 10.0, 5.0],
        reach_time=[1.0, 1.0, 1.0, 1.0, 1.0],
        trapped_time=[6.0, np.nan, np.nan, np.nan, 6.0],
        settle_bound=[0.0] * 5,
        settle_bound_x0=[0.0] * 5,
        reach_bound=[1.0] * 5,
        misses_target=[False] * 5,
    )
    yes, no = question_answers(rows, T1)["certified_trapped"]
    assert yes.tolist() == [True, False, False, False, False]
    assert no.tolist() == [False, True, False, False, False]


def test_rest_time_and_the_settled_answer_from_L():
    """Catches a rest time read past L_trusted_until, or a settled answer that depends on the label.

    rest_time: the first L-trusted saved time with L + slack ≤ rest_level (0 from x0; not past
    L_trusted_until); "settled" reads it whatever the label: an unresolved sample at rest by 3 s is
    settled yes and cannot-settle no, one at rest only after L parts is unresolved (row schema 7)."""
    s = lb.Settings()
    c = float(rest_level(P1))
    slack = lambda x: s.lyap_atol + s.verify_L_rtol * abs(x)  # noqa: E731  (a verified run)
    L = [50.0, 10.0, 1.0, c - 0.5 * slack(c), c - 2 * slack(c), 0.5 * c]
    dist = [3.0, 2.0, 0.5, 0.4, 0.3, 0.2]
    unres = lb.OUTCOMES.index("unresolved")
    out = _cert(_cert_traj(np.arange(6.0), unres, parted_at=1.5, L_parted_at=np.nan, verified=True), L, dist, s)
    assert float(out["rest_time"]) == 4.0  # at 3 s within the slack of the level: not yet
    early = _cert(_cert_traj(np.arange(6.0), unres, parted_at=1.5, L_parted_at=4.0, verified=True), L, dist, s)
    assert np.isnan(float(early["rest_time"]))
    at_x0 = _cert(_cert_traj(np.arange(6.0), LI), [c, *L[1:]], dist, s)  # an untrusted label: x0 alone
    assert float(at_x0["rest_time"]) == 0.0
    rows = _rows(
        outcome=[UN, UN, N],
        t_end=[10.0, 10.0, 10.0],
        trusted_until=[1.0, 1.0, 10.0],
        L_trusted_until=[10.0, 3.0, 10.0],
        rest_time=[4.0, 4.0, np.nan],
        reach_time=[1.0] * 3,
        trapped_time=[2.0] * 3,
        settle_bound=[0.0] * 3,
        settle_bound_x0=[0.0] * 3,
        reach_bound=[1.0] * 3,
        misses_target=[False] * 3,
    )
    a = question_answers(rows, T1)
    assert a["settled"][0].tolist() == [True, False, False] and a["settled"][1].tolist() == [False, False, True]
    assert a["cannot_settle"][1].tolist() == [True, False, False]
    # at rest before the mirror model took over: settled with or without the model's answers
    modelled = rows._replace(modelled_from=np.array([5.0, np.nan, np.nan]))
    a = question_answers(modelled, T1)
    assert a["settled"][0].tolist() == [True, False, False]
    assert a["settled_if_mirror_law"][0].tolist() == [True, False, False]
