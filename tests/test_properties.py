"""Property-based tests (hypothesis, issue 20): laws that hold for every input.

- parameter and state validation: random valid values are accepted and round-trip; any one field
  made invalid is refused with a message that names that field;
- certificates (docs/certificates.md): for random gains over decades and random states in D(L), the
  trap radius bounds the distance, the margin floors bound the margins, L is at least its floor and
  inside its band; on the settled set L is at most the settled level; the settle-time bound is
  monotone and 0 below the settled level;
- sweeps: interrupted + resumed = uninterrupted, bit for bit, for any worker counts; the
  per-sample answers of ``question_answers`` are never both yes and no on rows that agree with the
  certificates, and ``question_summary`` counts every sample once on any rows;
- Wilson intervals: 0 ≤ lo ≤ k/n ≤ hi ≤ 1, symmetric, and they cover the true p.

Plus deterministic checks of what docs/testing.md listed as not covered: ``gradient="reverse"``
(documented to give a non-finite gradient on this closed loop, so ``tune`` stops with
``non_finite_gradient``) and ``BatchLoss.reach_time``/``entry_time`` against a plain ``simulate``.

Every hypothesis test is derandomized (reproducible in CI) with small example counts, and every
compiled function is compiled once (fixed shapes, parameters traced).
"""

import tempfile
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lbcs_jax as lb
from lbcs_jax.certify import (
    dissipation_rate_bound,
    lyapunov_band,
    lyapunov_floor,
    margin_floors,
    settle_time_bound,
    settled_level,
    trap_radius,
)
from lbcs_jax.sweep import SweepResult, question_answers, question_summary, wilson_interval
from lbcs_jax.tune import DEFAULT_WEIGHTS, TUNE_SETTINGS, eval_batch, pack_gains, unpack_gains


def counterexamples(check, strategy, n):
    """Run ``check`` on ``n`` hypothesis examples and return the ones it fails on, without failing
    inside hypothesis: for the strict xfails, so that a known bug is not shrunk (slow) on every CI run
    and leaves no "failing example" patch behind."""
    found = []

    @props(n)
    @given(case=strategy)
    def run(case):
        try:
            check(case)
        except AssertionError as exc:
            found.append((case, str(exc)[:300]))

    run()
    return found


def props(n):
    """Hypothesis settings: n examples, reproducible (derandomized), no example database on disk."""
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


def logu(lo, hi):
    """Log-uniform floats in [lo, hi]."""
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda e: float(10.0**e))


def vec(elem, k):
    return st.lists(elem, min_size=k, max_size=k)


# ---- 1. parameter and state validation ------------------------------------------------------

# make_params keyword -> (group, field, trailing shape)
FIELDS = {
    "m": ("physical", "m", ()),
    "l": ("physical", "l", ()),
    "g": ("physical", "g", ()),
    "Ix": ("physical", "Ix", ()),
    "Iy": ("physical", "Iy", ()),
    "Iz": ("physical", "Iz", ()),
    "kappa": ("physical", "kappa", (6,)),
    "k_F": ("physical", "k_F", ()),
    "k_M": ("physical", "k_M", ()),
    "thrust_max": ("physical", "thrust_max", ()),
    "angle_max": ("limits", "angle_max", (3,)),
    "vel_max": ("limits", "vel_max", (6,)),
    "tau": ("target", "tau", (3,)),
    "radius": ("target", "radius", ()),
    "xi": ("gains", "xi", (3,)),
    "gamma": ("gains", "gamma", (6,)),
    "delta": ("gains", "delta", (6,)),
    "eps": ("gains", "eps", ()),
}
POSITIVE = set(FIELDS) - {"kappa", "tau"}  # kappa >= 0, tau any finite value
HALF_PI_BELOW = float(np.nextafter(np.pi / 2, 0.0))
PI_BELOW = float(np.nextafter(np.pi, 0.0))

positive = logu(1e-6, 1e6)


@st.composite
def valid_kwargs(draw):
    """Every make_params keyword with a random admissible value, as tuple, list or float64 array."""
    kw = {}
    for key, (_, _, shape) in FIELDS.items():
        if key == "kappa":
            elem = st.one_of(st.just(0.0), positive)
        elif key == "tau":
            elem = st.floats(-1e6, 1e6)
        else:
            elem = positive
        if key == "angle_max":
            v = [
                draw(st.floats(1e-6, HALF_PI_BELOW)),
                draw(st.floats(1e-6, HALF_PI_BELOW)),
                draw(st.floats(1e-6, PI_BELOW)),  # ψmax may exceed π/2
            ]
        elif shape:
            v = draw(vec(elem, shape[0]))
        else:
            v = draw(elem)
        if shape:
            v = draw(st.sampled_from([tuple, list, lambda a: np.asarray(a, np.float64)]))(v)
        kw[key] = v
    return kw


def field_label(key, idx=None):
    group, name, _ = FIELDS[key]
    return f"{group}.{name}" + ("" if idx is None else f"[{idx}]")


@props(40)
@given(kw=valid_kwargs())
def test_valid_params_are_accepted_and_round_trip(kw):
    p = lb.make_params(**kw)
    assert lb.params.validate_params(p) is p
    for key, (group, name, shape) in FIELDS.items():
        leaf = getattr(getattr(p, group), name)
        assert leaf.dtype == jnp.float64 and leaf.shape == shape, key
        np.testing.assert_array_equal(np.asarray(leaf), np.asarray(kw[key], dtype=np.float64), err_msg=key)
    # the default thrust limit is 2·m·g
    kw.pop("thrust_max")
    assert float(lb.make_params(**kw).physical.thrust_max) == 2.0 * kw["m"] * kw["g"]


def _kinds(key):
    """The ways field ``key`` can be made invalid."""
    kinds = ["nonfinite"] + (["nonpositive"] if key != "tau" else []) + (["shape"] if FIELDS[key][2] else [])
    return kinds + (["angle_bound"] if key == "angle_max" else [])


FIELD_KINDS = [(key, kind) for key in FIELDS for kind in _kinds(key)]


@st.composite
def one_invalid_field(draw, key, kind):
    """Valid keywords with field ``key`` made invalid in the way ``kind``; returns (kwargs, index or None)."""
    kw = draw(valid_kwargs())
    shape = FIELDS[key][2]
    idx = draw(st.integers(0, shape[0] - 1)) if shape else None
    if kind == "shape":
        k = shape[0]
        kw[key] = draw(
            st.one_of(
                st.integers(1, 8).filter(lambda n: n != k).map(lambda n: np.ones(n)),
                st.just(np.ones((k, 2))),  # the right length first, a wrong trailing shape
            )
        )
        return kw, None
    if kind == "nonfinite":
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    elif kind == "nonpositive":  # kappa: negative (0 is admissible there); the others: <= 0
        negative = positive.map(lambda v: -v)
        value = draw(negative if key == "kappa" else st.one_of(st.just(0.0), st.just(-0.0), negative))
    else:  # angle bound: φmax, θmax >= π/2 or ψmax >= π
        idx = draw(st.sampled_from([0, 1, 2]))
        bound = np.pi if idx == 2 else np.pi / 2
        value = draw(st.one_of(st.just(bound), st.floats(bound, 10.0)))
    if shape:
        a = np.asarray(kw[key], dtype=np.float64).copy()
        a[idx] = value
        kw[key] = a
    else:
        kw[key] = value
    return kw, idx


REASON = {"nonfinite": "finite", "nonpositive": "must be >", "shape": "trailing shape", "angle_bound": "must be <"}


@pytest.mark.parametrize("key, kind", FIELD_KINDS)
@props(6)
@given(data=st.data())
def test_one_invalid_field_is_refused_naming_it(key, kind, data):
    kw, idx = data.draw(one_invalid_field(key, kind))
    with pytest.raises((ValueError, TypeError)) as err:
        lb.make_params(**kw)
    msg = str(err.value)
    assert field_label(key, idx) in msg and REASON[kind] in msg, msg


@st.composite
def one_invalid_leaf(draw, key):
    """A valid Params with leaf ``key`` replaced by an invalid array (float32, non-finite, wrong shape)."""
    p = lb.make_params(**draw(valid_kwargs()))
    group, name, shape = FIELDS[key]
    good = np.asarray(getattr(getattr(p, group), name))
    kind = draw(st.sampled_from(["float32", "nonfinite"] + (["shape"] if shape else [])))
    if kind == "float32":
        leaf = good.astype(np.float32)
    elif kind == "nonfinite":
        leaf = good.copy()
        leaf[(draw(st.integers(0, shape[0] - 1)),) if shape else ()] = np.nan
    else:
        leaf = np.ones(shape[0] + draw(st.sampled_from([-1, 1])))
    sub = getattr(p, group)._replace(**{name: leaf})
    return p._replace(**{group: sub}), kind


@pytest.mark.parametrize("key", sorted(FIELDS))
@props(4)
@given(data=st.data())
def test_validate_params_names_an_invalid_leaf(key, data):
    p, kind = data.draw(one_invalid_leaf(key))
    with pytest.raises(ValueError) as err:
        lb.params.validate_params(p)
    assert field_label(key) in str(err.value), (kind, str(err.value))
    if kind == "float32":
        assert "float64" in str(err.value)


def test_make_params_names_a_float32_field():
    # found by this file (a strict xfail at first), fixed in make_params
    def check(case):
        kw, key = case
        kw[key] = np.asarray(kw[key], dtype=np.float32)
        with pytest.raises((ValueError, TypeError)) as err:
            lb.make_params(**kw)
        assert field_label(key) in str(err.value), str(err.value)

    bad = counterexamples(check, st.tuples(valid_kwargs(), st.sampled_from(sorted(FIELDS))), 10)
    assert not bad, bad[0][1]


@st.composite
def params_and_state(draw, allow_batch=False):
    """Random valid params and a state (or a batch of states, with ``allow_batch``) strictly inside
    D(L): angles and velocities up to 0.999 of their bounds."""
    p = lb.make_params(**draw(valid_kwargs()))
    batch = draw(st.booleans()) if allow_batch else False
    amax, vmax = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)
    n = draw(st.integers(1, 3)) if batch else None
    shape = (n,) if batch else ()
    frac = lambda k: np.asarray(draw(vec(st.floats(-0.999, 0.999), k * (n or 1)))).reshape(shape + (k,))
    pos = np.asarray(draw(vec(st.floats(-1e6, 1e6), 3 * (n or 1)))).reshape(shape + (3,))
    x = np.concatenate([pos, frac(3) * amax, frac(6) * vmax], axis=-1)
    return p, x


@props(30)
@given(case=params_and_state(allow_batch=True))
def test_valid_states_are_accepted_and_returned_unchanged(case):
    p, x = case
    out = lb.params.validate_state(x, p)
    assert out.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(out), x)


@pytest.mark.parametrize("i, kind", [(i, "nonfinite") for i in range(12)] + [(i, "bound") for i in range(3, 12)])
@props(5)
@given(case=params_and_state(), data=st.data())
def test_one_invalid_state_entry_is_named(i, kind, case, data):
    p, x = case
    x = x.copy()
    if kind == "nonfinite":
        x[i] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        want = f"x0[{i}] ({lb.paper.STATE_NAMES[i]}) must be finite"
    else:
        bound = float(np.concatenate([np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)])[i - 3])
        sign = data.draw(st.sampled_from([-1.0, 1.0]))
        x[i] = sign * data.draw(st.one_of(st.just(bound), st.floats(bound, 4 * bound)))
        want = f"|{lb.paper.STATE_NAMES[i]}| = "
    with pytest.raises(ValueError) as err:
        lb.params.validate_state(x, p)
    assert want in str(err.value), str(err.value)
    if kind == "bound":
        assert "outside D(L)" in str(err.value)


@props(10)
@given(case=params_and_state(), n=st.sampled_from([0, 11, 13]))
def test_wrong_state_shape_and_float32_are_refused(case, n):
    p, x = case
    with pytest.raises(ValueError, match=r"x0 must have shape \(\.\.\., 12\)"):
        lb.params.validate_state(np.zeros(n), p)
    with pytest.raises(TypeError, match="x0 has dtype float32"):
        lb.params.validate_state(x.astype(np.float32), p)


# ---- 2. certificates ------------------------------------------------------------------------

N_STATES = 64


@st.composite
def random_gains(draw):
    """Random gains log-uniform over decades (soft to stiff), limits, arm length, radius and target."""
    return lb.make_params(
        xi=draw(vec(logu(1e-2, 1e3), 3)),
        gamma=draw(vec(logu(1e-6, 1e2), 6)),
        delta=draw(vec(logu(1e-2, 1e3), 6)),
        eps=draw(logu(1e-12, 1.0)),
        angle_max=[draw(st.floats(0.05, 1.55)), draw(st.floats(0.05, 1.55)), draw(st.floats(0.05, 3.1))],
        vel_max=draw(vec(logu(0.1, 10.0), 6)),
        l=draw(logu(1e-2, 1.0)),
        radius=draw(logu(0.1, 10.0)),
        tau=draw(vec(st.floats(-100.0, 100.0), 3)),
    )


def _fractions(rng, shape, top):
    """Fractions in [-top, top], a quarter of them at ±top exactly (the corners)."""
    f = rng.uniform(-top, top, shape)
    return np.where(rng.uniform(size=shape) < 0.25, np.sign(f) * top, f)


def domain_states(p, seed):
    """N_STATES states in D(L): angles and velocities up to 0.999 of their bounds, distances over decades."""
    rng = np.random.default_rng(seed)
    amax, vmax = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)
    e = rng.normal(size=(N_STATES, 3)) * 10.0 ** rng.uniform(-6, 2, (N_STATES, 1))
    e[0] = 0.0  # the target itself
    ang = _fractions(rng, (N_STATES, 3), 0.999) * amax
    vel = _fractions(rng, (N_STATES, 6), 0.999) * vmax
    ang[1], vel[1] = 0.0, 0.0  # level and at rest: where the trap is tight
    return np.c_[np.asarray(p.target.tau) + e, ang, vel]


_vL = jax.vmap(lb.paper.lyapunov, (0, None))


@jax.jit
def _certificates_at(xs, p, ts):
    L = _vL(xs, p)
    trap = jax.vmap(trap_radius, (0, None))(L, p)
    S, D = jax.vmap(margin_floors, (0, None))(L, p)
    margins = jax.vmap(lb.paper.domain_margins, (0, None))(xs, p)
    low, up = lyapunov_band(L, ts, p)
    return L, trap, S, D, margins, lyapunov_floor(p), low, up


@props(60)
@given(p=random_gains(), seed=st.integers(0, 2**32 - 1))
def test_trap_margins_floor_and_band_hold_at_random_states(p, seed):
    xs = domain_states(p, seed)
    assert bool(np.all(np.asarray(jax.vmap(lb.paper.in_domain, (0, None))(xs, p))))
    rng = np.random.default_rng(seed + 1)
    ts = np.r_[0.0, 10.0 ** rng.uniform(-3, 8, N_STATES - 1)]
    L, trap, S, D, margins, floor, low, up = (np.asarray(a) for a in _certificates_at(xs, p, ts))
    dist = np.linalg.norm(xs[:, :3] - np.asarray(p.target.tau), axis=1)
    assert np.all(dist <= trap), np.max(dist / trap)
    # independent margins: ½(amax² − a²), ½(vmax² − v²)
    bounds = np.r_[np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)]
    np.testing.assert_allclose(margins, 0.5 * (bounds - np.abs(xs[:, 3:])) * (bounds + np.abs(xs[:, 3:])), rtol=1e-12)
    assert np.all(margins[:, :3] >= S) and np.all(margins[:, 3:] >= D)
    # L's floor: ε²·B_min with B_min = Σ 2ξ/amax² + Σ 2γ/vmax², computed here
    gn = p.gains
    b_min = np.sum(2 * np.asarray(gn.xi) / bounds[:3] ** 2) + np.sum(2 * np.asarray(gn.gamma) / bounds[3:] ** 2)
    assert floor <= float(gn.eps) ** 2 * b_min and floor == pytest.approx(float(gn.eps) ** 2 * b_min, rel=1e-10)
    assert np.all(L >= floor)
    # the band
    assert np.all(low <= up) and np.all(low >= floor)
    np.testing.assert_array_equal(up, L)
    assert low[0] <= L[0]


def settled_states(p, seed, r, s, w, a):
    """N_STATES states in the settled set, half of each coordinate at its tolerance exactly."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(N_STATES, 3))
    radial = np.where(rng.uniform(size=(N_STATES, 1)) < 0.5, 1.0, rng.uniform(size=(N_STATES, 1)) ** (1 / 3))
    e = d / np.linalg.norm(d, axis=1, keepdims=True) * r * radial
    tol = np.r_[a * np.asarray(p.limits.angle_max), [s] * 3, [w] * 3]
    f = np.where(rng.uniform(size=(N_STATES, 9)) < 0.5, 1.0, rng.uniform(size=(N_STATES, 9)))
    return np.c_[np.asarray(p.target.tau) + e, rng.choice([-1.0, 1.0], (N_STATES, 9)) * f * tol]


@jax.jit
def _settled(xs, p, r, s, w, a, Ls):
    tol = dict(radius=r, speed_tol=s, rate_tol=w, angle_tol_frac=a)
    bound = jax.vmap(lambda L: settle_time_bound(L, p, **tol))(Ls)
    return _vL(xs, p), settled_level(p, **tol), bound, dissipation_rate_bound(p)


@st.composite
def settled_tolerances(draw, p):
    vmax = np.asarray(p.limits.vel_max)
    r = draw(st.one_of(st.just(float(p.target.radius)), logu(1e-3, 10.0)))
    s = draw(st.floats(1e-3, 0.999)) * float(np.min(vmax[:3]))
    w = draw(st.floats(1e-3, 0.999)) * float(np.min(vmax[3:]))
    a = draw(st.floats(0.0, 0.999))
    return r, s, w, a


@props(60)
@given(data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_settled_level_bounds_L_on_the_settled_set_and_the_settle_time(data, seed):
    p = data.draw(random_gains())
    r, s, w, a = data.draw(settled_tolerances(p))
    xs = settled_states(p, seed, r, s, w, a)
    rng = np.random.default_rng(seed + 2)
    Ls = np.zeros(N_STATES)  # filled below with levels around the settled level
    L, ls, _, R = (np.asarray(v) for v in _settled(xs, p, r, s, w, a, Ls))
    assert np.isfinite(ls) and np.all(L <= ls), np.max(L / ls)
    Ls = np.sort(np.r_[ls, ls * 10.0 ** rng.uniform(-3, 6, N_STATES - 1)])
    *_, bound, _ = (np.asarray(v) for v in _settled(xs, p, r, s, w, a, Ls))
    assert np.all(np.diff(bound) >= 0) and np.all(bound >= 0)
    assert np.all(bound[Ls <= ls] == 0)
    # (L − L_Σ)/R with R = Σ δ vmax², computed here, where the difference is not a cancellation
    R_here = np.sum(np.asarray(p.gains.delta) * np.asarray(p.limits.vel_max) ** 2)
    assert float(R) == pytest.approx(R_here, rel=1e-11)  # R carries the 1e-12 outward rounding
    far = Ls > 1.01 * ls
    np.testing.assert_allclose(bound[far], (Ls[far] - ls) / R_here, rtol=1e-9)


@props(4)
@given(p=random_gains(), seed=st.integers(0, 2**32 - 1), t1=logu(1e-2, 1e7))
def test_certify_agrees_with_the_bounds_at_its_start(p, seed, t1):
    xs = domain_states(p, seed)[:4]
    c = lb.certify(xs, p, t1=t1)
    L = np.asarray(_vL(xs, p))
    np.testing.assert_allclose(c.L0, L, rtol=1e-14)  # another compiled program: rounding may differ
    assert np.all(np.linalg.norm(xs[:, :3] - np.asarray(p.target.tau), axis=1) <= c.trap_radius)
    m = np.asarray(jax.vmap(lb.paper.domain_margins, (0, None))(xs, p))
    assert np.all(m[:, :3] >= c.min_S) and np.all(m[:, 3:] >= c.min_D)
    assert np.all(c.L_lower_t1 <= c.L0) and np.all(c.settle_time_bound >= 0)
    np.testing.assert_array_equal(c.cannot_settle_by_t1, c.settle_time_bound > t1)
    np.testing.assert_array_equal(c.settle_time_bound == 0, c.L0 * (1 - 1e-12) <= c.settled_level)


# ---- 3. sweep invariants ----------------------------------------------------------------------

SWEEP_SETTINGS = lb.Settings(solver="tsit5", rtol=1e-6, atol=1e-8, n_save=11, max_steps=2000)
SWEEP_T1 = 0.3
SWEEP_KW = dict(lanes=2, chunk_size=2, progress=False)


def sweep_starts(params):
    tau = np.asarray(params.target.tau)
    x0s = np.zeros((4, 12))
    x0s[:, :3] = tau + np.array([[0.0, 0.0, -0.6], [0.3, 0.0, -0.2], [0.0, -0.4, 0.3], [0.2, 0.2, 0.7]])
    x0s[2, 3:6] = [0.1, -0.05, 0.2]
    x0s[3, 6:9] = [0.0, 0.3, -0.2]
    return x0s


@pytest.fixture(scope="module")
def sweep_case():
    p = lb.scenario(1).params
    x0s = sweep_starts(p)
    ref = lb.sweep(x0s, p, SWEEP_T1, settings=SWEEP_SETTINGS, workers=1, **SWEEP_KW)
    assert len(ref.outcome) == 4
    return p, x0s, ref


def assert_rows_equal(a, b, rows=slice(None)):
    for f in SweepResult._fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f)[rows], err_msg=f)


@props(3)
@given(max_chunks=st.sampled_from([1]), workers_a=st.sampled_from([1, 2]), workers_b=st.sampled_from([1, 2]))
def test_resumed_sweep_equals_the_uninterrupted_one(sweep_case, max_chunks, workers_a, workers_b):
    p, x0s, ref = sweep_case
    with tempfile.TemporaryDirectory() as d:
        kw = dict(out_dir=d, max_chunks=max_chunks, workers=workers_a, **SWEEP_KW)
        part = lb.sweep(x0s, p, SWEEP_T1, settings=SWEEP_SETTINGS, **kw)
        assert len(part.outcome) == 2 * max_chunks
        assert len(list((Path(d) / "chunks").glob("chunk_*.npz"))) == max_chunks
        assert_rows_equal(part, ref, slice(0, 2 * max_chunks))
        timing = {}
        resumed = lb.sweep(
            x0s, p, SWEEP_T1, settings=SWEEP_SETTINGS, out_dir=d, workers=workers_b, timing=timing, **SWEEP_KW
        )
    assert timing["n_loaded"] == 2 * max_chunks and timing["n_computed"] == 4 - 2 * max_chunks
    assert_rows_equal(resumed, ref)


@props(2)
@given(workers=st.sampled_from([2, 1]))
def test_sweep_rows_do_not_depend_on_workers(sweep_case, workers):
    p, x0s, ref = sweep_case
    assert_rows_equal(lb.sweep(x0s, p, SWEEP_T1, settings=SWEEP_SETTINGS, workers=workers, **SWEEP_KW), ref)


C, N = lb.OUTCOMES.index("converged"), lb.OUTCOMES.index("not_converged")
QUESTIONS = ("reaches", "certified_trapped", "settled", "cannot_settle")


@st.composite
def hand_built_rows(draw, consistent=False):
    """A SweepResult with random outcomes and times (the columns question_answers reads; others NaN).

    ``consistent``: the rows agree with the (rigorous) certificates, as those of any faithful
    integration do: a converged sample's settle bound is ≤ t1, and a sample within r_τ at a trusted
    saved time has a reach bound ≤ that time and is not "provably never within r_τ".
    """
    t1 = draw(st.floats(0.1, 100.0))
    n = draw(st.integers(1, 12))

    def time_or(*special):
        """One of the special values, a time before t1 or one after it, about equally often."""
        which = draw(st.sampled_from([*range(len(special)), "before", "after"]))
        if which == "before":
            return draw(st.floats(0.0, 1.0, exclude_max=True)) * t1
        if which == "after":
            return draw(st.floats(1.0, 3.0, exclude_min=True)) * t1
        return special[which]

    rows = []
    for _ in range(n):
        o = draw(st.integers(0, len(lb.OUTCOMES) - 1))
        finished = o in (C, N)
        t_end = t1 if finished else draw(st.floats(0.0, 1.0)) * t1  # finished runs end at the horizon
        until = draw(st.sampled_from([0.0, t_end])) if not finished or draw(st.booleans()) else t_end
        row = dict(
            outcome=o,
            t_end=t_end,
            trusted_until=until
            if o in (C, N, lb.OUTCOMES.index("max_steps"), lb.OUTCOMES.index("unresolved"))
            else 0.0,
            reach_time=time_or(np.nan, 0.0, t1),
            trapped_time=time_or(np.nan, 0.0, t1),
            settle_bound=time_or(0.0, t1),
            reach_bound=time_or(0.0, t1),
            misses_target=draw(st.booleans()),
        )
        if consistent:
            if o == C:
                row["settle_bound"] = min(row["settle_bound"], t1)
            if np.isfinite(row["reach_time"]) and row["reach_time"] <= min(row["trusted_until"], t1):
                row["reach_bound"] = min(row["reach_bound"], row["reach_time"])
                row["misses_target"] = False
        row["settle_bound_x0"] = draw(st.floats(0.0, 1.0)) * row["settle_bound"]
        rows.append(row)
    cols = {f: np.full(n, np.nan) for f in SweepResult._fields}
    cols.update({k: np.asarray([r[k] for r in rows]) for k in rows[0]})
    cols["outcome"] = cols["outcome"].astype(np.int32)
    return SweepResult(**cols), t1


def overlaps(res, t1):
    """{question: samples answered both yes and no by question_answers}; asserts the masks' shapes and
    that a converged sample is always settled-yes."""
    a = question_answers(res, t1)
    conv = np.asarray(res.outcome) == C
    out = {}
    for q in QUESTIONS:
        yes, no = (np.asarray(v, bool) for v in a[q])
        assert yes.shape == no.shape == conv.shape
        out[q] = yes & no
    assert np.all(a["settled"][0][conv]) and not np.any(a["settled"][1][conv])  # converged: settled yes
    return out


@props(60)
@given(case=hand_built_rows(consistent=True))
def test_question_answers_are_never_yes_and_no_on_certificate_consistent_rows(case):
    res, t1 = case
    for q, both in overlaps(res, t1).items():
        assert not np.any(both), (q, np.flatnonzero(both))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "both yes and no" warning either
        s = question_summary(res, t1)
    for q in QUESTIONS:
        assert s[q]["n_yes"] + s[q]["n_no"] + s[q]["n_unresolved"] == len(res.outcome)
        assert s[q]["n_inconsistent"] == 0


@props(60)
@given(case=hand_built_rows())
def test_question_summary_never_counts_a_sample_both_ways_on_any_rows(case):
    # Rows that contradict a certificate (an inaccurate trusted integration) may be answered both yes
    # and no by question_answers; question_summary counts them once, as unresolved, with a warning.
    res, t1 = case
    both = overlaps(res, t1)
    assert not np.any(both["certified_trapped"]) and not np.any(both["settled"])  # disjoint by construction
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = question_summary(res, t1)
    a = question_answers(res, t1)
    for q in QUESTIONS:
        yes, no = (np.asarray(v, bool) for v in a[q])
        assert s[q]["n_yes"] == int(np.sum(yes & ~no)) and s[q]["n_no"] == int(np.sum(no & ~yes))
        assert s[q]["n_yes"] + s[q]["n_no"] + s[q]["n_unresolved"] == len(res.outcome)
        assert s[q]["n_inconsistent"] == int(np.sum(both[q]))
    n_warned = sum("both yes and no" in str(w.message) for w in caught)
    assert n_warned == sum(bool(np.any(b)) for b in both.values())


# ---- 4. Wilson intervals ------------------------------------------------------------------------


@props(200)
@given(data=st.data(), n=st.one_of(st.integers(2, 50), st.integers(2, 10**12)))
def test_wilson_interval_brackets_the_observed_fraction(data, n):
    k = data.draw(st.one_of(st.sampled_from([1, n - 1]), st.integers(1, n - 1)))  # 0 < k < n; the ends below
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)
    assert lo < hi
    lo2, hi2 = wilson_interval(n - k, n)  # symmetric under k -> n − k
    assert lo == pytest.approx(1 - hi2, abs=1e-12) and hi == pytest.approx(1 - lo2, abs=1e-12)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_wilson_interval_contains_an_observed_0_or_1():
    # found by this file (a strict xfail at first), fixed in wilson_interval
    # exhaustive over n ≤ 200 (hypothesis's small-n bias missed every failing n in 30 examples)
    bad = []
    for n in range(1, 201):
        for k in (0, n):
            lo, hi = wilson_interval(k, n)
            if not (0.0 <= lo <= k / n <= hi <= 1.0):
                bad.append((k, n, lo, hi))
    assert not bad, bad[:4]


def test_wilson_interval_covers_the_true_p():
    rng = np.random.default_rng(20)
    n = 100_000
    for p in (0.01, 0.3, 0.5, 0.9):
        lo, hi = wilson_interval(round(p * n), n)
        assert lo <= p <= hi
        assert hi - lo == pytest.approx(2 * 1.959964 * np.sqrt(p * (1 - p) / n), rel=1e-2)
        ks = rng.binomial(n, p, 400)
        covered = np.mean([lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in ks)])
        assert 0.92 <= covered <= 0.98, (p, covered)  # 95 % nominal; 400 trials: ±2.7 standard errors


# ---- deterministic: reverse-mode gradients, BatchLoss.reach_time / entry_time -------------------

BENIGN_DELTA = (1000.0, 1000.0, 1000.0, 2.0, 1.0, 5.0)  # as tests/test_tune.py: every start converges
TUNE_SET = TUNE_SETTINGS._replace(n_save=51)


def test_reverse_mode_gradient_is_non_finite_and_tune_stops():
    # tune.py's docstring: gradient="reverse" returns NaN on this closed loop even when every sample
    # is trusted, and tune then stops with non_finite_gradient (no update applied).
    p = lb.scenario(1, delta=BENIGN_DELTA).params
    x0 = np.zeros((1, 12))
    x0[0, :3] = np.asarray(p.target.tau) + [0.5, -0.4, -0.6]
    x0[0, 3:6] = [0.1, -0.2, 0.1]
    res = lb.tune(p, x0, x0, 1.0, settings=TUNE_SET, gradient="reverse", steps=3, progress=False)
    assert res.stopped == "non_finite_gradient" and len(res.history) == 1
    row = res.history[0]
    assert row["train"]["n_trusted"] == 1 and row["train"]["n_masked"] == 0  # trusted, yet no gradient
    assert row["grad"] == [None] * 6 and row["grad_norm"] is None
    assert row["theta"] == [float(v) for v in np.asarray(pack_gains(p))]  # no update applied
    np.testing.assert_array_equal(res.final_params.gains.delta, unpack_gains(pack_gains(p), p).gains.delta)
    # the loss value itself is the forward-mode evaluation's (adjoints do not change forward values)
    assert row["train"]["loss"] == pytest.approx(row["val"]["loss"], rel=1e-12)
    assert np.isfinite(row["train"]["loss"]) and row["train"]["loss"] > 0


def expected_times(ts, dist, radius, reach_tol):
    """From a plain simulate: first saved time within r_τ; first saved time after which |e| ≤ reach_tol up to T."""
    inside = dist <= radius
    entry = ts[np.argmax(inside)] if inside.any() else np.nan
    out = np.flatnonzero(dist > reach_tol)
    if out.size == 0:
        reach = ts[0]
    elif out[-1] == len(ts) - 1:
        reach = np.nan
    else:
        reach = ts[out[-1] + 1]
    return entry, reach


@pytest.mark.parametrize(
    "delta, offset, want",
    [
        # (entry, reach) read off a plain simulate; what each case exercises
        (BENIGN_DELTA, (0.5, -0.4, -0.6), "entry at 0, reach late"),
        (BENIGN_DELTA, (1.0, 0.6, -0.5), "entry after 0"),
        (BENIGN_DELTA, (2.5, -1.5, 1.0), "never within reach_tol"),
        ((60.0, 60.0, 60.0, 2.0, 1.0, 5.0), (0.3, 0.0, 0.0), "inside reach_tol, out, back to stay"),
        ((60.0, 60.0, 60.0, 2.0, 1.0, 5.0), (1.5, 0.0, 0.0), "inside reach_tol, out at T"),
    ],
)
def test_batch_loss_reach_and_entry_times_against_simulate(delta, offset, want):
    p = lb.scenario(1, delta=delta).params
    T, reach_tol, radius = 5.0, 0.05, float(p.target.radius)
    x0 = np.zeros(12)
    x0[:3] = np.asarray(p.target.tau) + offset
    x0[3:6] = [0.05, -0.1, 0.1]
    tr = lb.simulate(x0, p, T, settings=TUNE_SET)
    assert tr.label in ("converged", "not_converged")
    ts = np.asarray(tr.ts)
    dist = np.linalg.norm(np.asarray(tr.xs)[:, :3] - np.asarray(p.target.tau), axis=1)
    # no saved distance so close to a threshold that batched rounding could move it across
    assert np.min(np.abs(dist - reach_tol)) > 1e-4 and np.min(np.abs(dist - radius)) > 1e-4
    entry, reach = expected_times(ts, dist, radius, reach_tol)
    first_in = ts[np.argmax(dist <= reach_tol)] if np.any(dist <= reach_tol) else np.nan
    case = {
        "entry at 0, reach late": entry == 0 and reach > 1.0,
        "entry after 0": entry > 0 and np.isfinite(reach),
        "never within reach_tol": entry > 0 and np.isnan(reach) and np.isnan(first_in),
        "inside reach_tol, out, back to stay": np.isfinite(reach) and first_in < reach,
        "inside reach_tol, out at T": np.isnan(reach) and np.isfinite(first_in),
    }
    assert case[want], (want, entry, reach, first_in)
    r = eval_batch(pack_gains(p), jnp.asarray(x0[None]), p, T, TUNE_SET, DEFAULT_WEIGHTS, ("delta",))
    assert lb.OUTCOMES[int(r.outcome[0])] == tr.label and bool(r.trusted[0])
    np.testing.assert_array_equal(np.asarray(r.entry_time), [entry])
    np.testing.assert_array_equal(np.asarray(r.reach_time), [reach])
