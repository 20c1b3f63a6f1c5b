"""Through the arrival: the float64 model against the extended-precision vertical reference, 0–300 s.

The reference (``studies/data/vertical_reference.json``, written by ``studies/vertical_reference.py``)
integrates the exact vertical reduction of scenario 1 (l → 0, x = y = 0, v = w = 0, level, at rest in
rotation; e0 = −85 m, u0 = 0.5 m/s) by an mpmath Taylor method at 50 digits, checked at 40. It is
independent of the code under test: other equations (the reduced 2-state model), other coordinates
(natural u, not tanh), other arithmetic, another method family. See docs/numerics.md.
"""

import json

import numpy as np
import pytest
import vertical_reference as vr

import lbcs_jax as lb
from lbcs_jax.simulate import STIFF_STEP_CONTROL

TURN_AROUND = (165.0, 170.0)  # the reference turns at ≈ 165.5 s (u: +umax → −umax)


@pytest.fixture(scope="module")
def reference():
    doc = json.loads(vr.DATA.read_text())
    assert doc["fingerprint"] == vr.reference_fingerprint(lb.scenario(1).params), (
        f"{vr.DATA} was computed for other Table 1 values: rerun studies/vertical_reference.py"
    )
    return {r["t"]: (float(r["e"]), float(r["u"]), float(r["one_minus_u"])) for r in doc["rows"]}, doc


def _vertical_start(l):
    sc = lb.scenario(1, l=l)
    x0 = np.asarray(sc.x0).copy()
    x0[6] = x0[7] = 0.0  # v = w = 0: the vertical start
    return sc.params, x0


def _run(l, tol):
    params, x0 = _vertical_start(l)
    s = lb.Settings(solver="kvaerno5", rtol=tol, atol=tol, max_steps=200_000, n_save=61, **STIFF_STEP_CONTROL)
    return lb.simulate(x0, params, 300.0, settings=s)


@pytest.fixture(scope="module")
def papers_l_run():
    return _run(0.2, 1e-10)


def _height_errors(tr, ref):
    ts, ys = np.asarray(tr.ts), np.asarray(tr.ys)
    out = {}
    for t, (e, _, _) in ref.items():
        i = np.flatnonzero(np.abs(ts - t) < 1e-9)
        if i.size:
            out[t] = (ys[i[0], 2], e)
    return out


def test_the_reference_is_self_consistent_and_shows_the_overshoot(reference):
    ref, doc = reference
    assert doc["method"]["max_e_diff_m"] < 1e-15  # 50 digits against 40 (measured 5e-23 m)
    assert min(ref) == 0.0 and max(ref) == 300.0
    # it crosses the target at the bound, without braking, and is symmetric about the crossing
    assert ref[84.99][0] < 0 < ref[85.01][0]
    assert ref[84.99][2] == pytest.approx(ref[85.01][2], rel=2e-3)  # 1 − u/umax ∝ G (docs/numerics.md)
    assert ref[84.99][2] < 1e-16
    # it turns 80 m above the target and comes back through it at the lower bound by 250 s
    assert ref[165.0][0] > 79.9 and ref[165.0][1] > 0 and ref[170.0][1] < -0.99
    assert ref[248.0][0] > 0 > ref[250.0][0]
    assert ref[300.0][0] < -50 and ref[300.0][1] < -0.99


def test_float64_model_with_the_papers_l_follows_the_reference_to_300_s(papers_l_run, reference):
    ref, _ = reference
    tr = papers_l_run
    assert tr.label == "not_converged", tr.label  # valid to 300 s, still moving
    L = np.asarray(tr.L)
    assert np.all(np.diff(L) <= 1e-9 * L[:-1])  # L non-increasing through both crossings
    errs = _height_errors(tr, ref)
    assert len(errs) >= 30
    for t, (z, e) in errs.items():
        if t < TURN_AROUND[0]:
            # through the first crossing: the reference to 1e-9 relative (l's effect is below it)
            assert abs(z - e) <= 1e-9 * max(1.0, abs(e)), t
        elif t > TURN_AROUND[1]:
            # after the turn-around: 8.5e-4 m measured, of which 6.4e-4 m is l = 0.2 itself (the
            # l = 0.2 runs converge to it as rtol tightens; l = 1e-8 converges to the reference)
            assert abs(z - e) <= 2e-3, t
    lateral = np.max(np.abs(np.asarray(tr.ys)[:, 0:2]))
    assert lateral < 1e-7  # l couples the attitude into x, y: nanometres, below any tolerance here


def test_agreement_with_the_reference_improves_as_the_tolerance_tightens(reference):
    """With l → 0 the model is the reduction: the error after the turn-around shrinks ≈ 10× per decade
    of rtol (measured 1.9e-3, 2.1e-4, 2.3e-5, 2.4e-6 m at 1e-9 … 1e-12, t = 170 s)."""
    ref, _ = reference

    def worst(tol):
        errs = _height_errors(_run(1e-8, tol), ref)
        return max(abs(z - e) for t, (z, e) in errs.items() if t > TURN_AROUND[1])

    loose, tight = worst(1e-9), worst(1e-10)
    assert tight < loose / 4, (loose, tight)
    assert tight < 5e-4
