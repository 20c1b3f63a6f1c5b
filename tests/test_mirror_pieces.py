"""The mirror model's pieces on hand-built states: the ball geometry of lbcs_jax.mirror (approach, axial,
across_amplitude, the masks), set_aside / put_back / d_over_g against formulas written out here,
crossing._MirrorModel's entry/exit detection, switch and bookkeeping with a recording field, and how
label_solution turns the model's record into labels and fields. No integration except two short runs at
the end; expectations never come from the code under test (numpy formulas, exact binary distances,
thresholds hit exactly). Each test's docstring says first which wrong answer it catches."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax import crossing, mirror
from lbcs_jax.crossing import _MirrorModel
from lbcs_jax.formulation import FORMULATIONS, barrier_lyapunov
from lbcs_jax.mirror import (
    APPROACH_RTOL,
    APPROACH_SPEED_FRAC,
    PREMISE_RTOL,
    Passages,
    across_amplitude,
    approach,
    axial,
    d_over_g,
    freeze_lateral,
    lateral_mask,
    put_back,
    set_aside,
)
from lbcs_jax.simulate import (
    CONVERGED,
    LYAPUNOV_INCREASE,
    MAX_STEPS,
    MAX_STEPS_REACHED,
    NOT_CONVERGED,
    UNRESOLVED,
    label_solution,
)

BAR = FORMULATIONS["barrier"]
LAT = [0, 1, 6, 7]  # the internal entries of the channels across z: e_x, e_y, η_v, η_w
R = 0.125  # a ball radius that is a binary fraction: distances along one axis are exact


@pytest.fixture(autouse=True)
def _eager(request):
    """Op by op: lax.cond / fori_loop run their Python branches and nothing is compiled per call (several
    times faster here); label_solution's vmaps are faster traced, and the last test runs the traced path."""
    if any(k in request.node.name for k in ("label_solution", "short_run", "through_the_solver")):
        yield
        return
    with jax.disable_jit():
        yield


@pytest.fixture(scope="module")
def p():
    """All-different limits and gains (Table 1 has vmax = 1 on every axis, ε = 1e-12)."""
    return lb.make_params(
        vel_max=(0.8, 1.1, 1.3, 1.0, 0.9, 1.2),
        eps=0.05,
        xi=(40.0, 50.0, 60.0),
        gamma=(0.5, 0.4, 1e-6, 50.0, 40.0, 30.0),
    )


def _y(e=(0.0, 0.0, -0.1), ang=(0.0, 0.0, 0.0), eta=(0.0, 0.0, 6.0, 0.0, 0.0, 0.0)):
    return jnp.asarray(np.r_[e, ang, eta], float)


def _vel(y, p):
    return np.asarray(p.limits.vel_max) * np.tanh(np.asarray(y)[6:12])


def _margins(y, p):
    y = np.asarray(y)
    amax, vmax = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max)
    S = 0.5 * (amax**2 - y[3:6] ** 2)
    D = 0.5 * vmax**2 / np.cosh(y[6:12]) ** 2
    return S, D


def _G(y, p):
    e = np.asarray(y)[0:3]
    return 0.5 * np.sum(e * e) + float(p.gains.eps) ** 2


# --- mirror.py: the ball geometry ----------------------------------------------------------------


def test_approach_distance_rate_axis_and_offset(p):
    """Catches a wrong distance, axis (not the largest |e_k|), offset or rate, and a NaN rate at the target.

    |e| = 0.13 (3-4-12 triangle), axis = the largest |e_k| (negative z here), the offset across it
    0.05, the rate e·vel/|e|; at the target the rate is 0, not NaN."""
    y = _y(e=(0.03, -0.04, -0.12), eta=(0.2, -0.3, 1.5, 0.1, 0.2, 0.3))
    d, rate, axis, across = approach(y, p, BAR)
    vel = _vel(y, p)[0:3]
    assert float(d) == pytest.approx(0.13, rel=1e-15)
    assert int(axis) == 2
    assert float(across) == pytest.approx(0.05, rel=1e-14)
    assert float(rate) == pytest.approx(np.dot([0.03, -0.04, -0.12], vel) / 0.13, rel=1e-13)
    d, rate, axis, across = approach(_y(e=(-0.5, 0.02, 0.1)), p, BAR)  # the largest |e_k| is negative x
    assert int(axis) == 0 and float(across) == pytest.approx(np.hypot(0.02, 0.1), rel=1e-14)
    d, rate, axis, across = approach(_y(e=(0.0, 0.0, 0.0)), p, BAR)
    assert float(d) == 0.0 and float(rate) == 0.0 and float(across) == 0.0
    d, rate, axis, across = approach(_y(e=(0.0, 0.0, -R), eta=(0, 0, 0.5, 0, 0, 0)), p, BAR)
    assert float(d) == R and float(across) == 0.0  # exactly on one axis: no offset
    assert float(rate) == pytest.approx(-1.3 * np.tanh(0.5), rel=1e-14)


def _identity_form(lyapunov=None):
    """position_error = y[0:3], velocities = y[6:12] as they are: thresholds can be hit exactly."""
    return SimpleNamespace(
        position_error=lambda y, params: y[0:3],
        from_internal=lambda y, params: y,
        lyapunov=lyapunov,
    )


def test_axial_needs_z_a_narrow_offset_and_the_speed_bound_towards_the_target(p):
    """Catches a passage called axial off z, with an offset over APPROACH_RTOL·R, below the speed bound, away from the
    target, or with the speed read along another axis."""
    form = _identity_form()
    vz = APPROACH_SPEED_FRAC * 1.3  # exactly the threshold on vmax_z = 1.3
    below = _y(e=(0.0, 0.0, -0.1), eta=(0.7, 0.6, vz, 0.1, 0.2, 0.3))
    above = _y(e=(0.0, 0.0, 0.1), eta=(0.7, 0.6, -vz, 0.1, 0.2, 0.3))
    edge = APPROACH_RTOL * R
    for y in (below, above):
        assert bool(axial(y, 2, edge, R, p, form))
        assert not bool(axial(y, 2, np.nextafter(edge, 1.0), R, p, form))
    # away from the target, or a hair below the bound: not pinned
    assert not bool(axial(below.at[8].set(-vz), 2, 0.0, R, p, form))
    assert not bool(axial(below.at[8].set(np.nextafter(vz, 0.0)), 2, 0.0, R, p, form))
    assert not bool(axial(above.at[8].set(vz), 2, 0.0, R, p, form))
    # along x or y at its own bound (vmax 0.8, 1.1): declined, only vertical passages are modelled
    ax = _y(e=(-0.1, 0.0, 0.0), eta=(0.8, 0.0, 0.0, 0, 0, 0))
    ay = _y(e=(0.0, 0.1, 0.0), eta=(0.0, -1.1, 0.0, 0, 0, 0))
    assert not bool(axial(ax, 0, 0.0, R, p, form)) and not bool(axial(ay, 1, 0.0, R, p, form))
    # the speed is the one along the axis given (not u where another axis is asked about)
    assert not bool(axial(below.at[8].set(0.0), 2, 0.0, R, p, form))


def test_across_amplitude_is_the_hand_formula(p):
    """Catches an across amplitude other than sqrt(2·aside/(3 + B)), or nonzero for a part that carries nothing."""
    y = _y(e=(1e-3, -2e-3, -0.1), ang=(0.1, -0.2, 0.3), eta=(0.05, -0.04, 6.0, 0.3, -0.2, 0.1))
    S, D = _margins(y, p)
    B = np.sum(np.asarray(p.gains.xi) / S) + np.sum(np.asarray(p.gains.gamma) / D)
    for aside in (0.25, 3.0):
        want = np.sqrt(2.0 * aside / (3.0 + B))
        assert float(across_amplitude(y, aside, p, BAR)) == pytest.approx(want, rel=1e-13)
    assert float(across_amplitude(y, -1.0, p, BAR)) == 0.0  # a part that carries nothing reaches nothing


def test_lateral_mask_and_freeze_lateral():
    """Catches a lateral mask or freeze on the wrong channels, or a freeze applied when it is off."""
    for axis, want in [(0, [0, 1, 1]), (1, [1, 0, 1]), (2, [1, 1, 0])]:
        np.testing.assert_array_equal(np.asarray(lateral_mask(axis)), [*want, 0, 0, 0, *want, 0, 0, 0])
    ydot = jnp.arange(1.0, 13.0)
    np.testing.assert_array_equal(np.asarray(freeze_lateral(ydot, False, 2)), np.arange(1.0, 13.0))
    held = np.arange(1.0, 13.0)
    held[LAT] = 0.0
    np.testing.assert_array_equal(np.asarray(freeze_lateral(ydot, True, 2)), held)
    held = np.arange(1.0, 13.0)
    held[[1, 2, 7, 8]] = 0.0
    np.testing.assert_array_equal(np.asarray(freeze_lateral(ydot, jnp.asarray(True), 0)), held)


# --- mirror.py: set aside, put back, D_a/G ---------------------------------------------------------


def _d_over_g_by_hand(y, axis, p):
    return _margins(y, p)[1][axis] / _G(y, p)


def test_d_over_g_is_the_velocity_margin_over_G(p):
    """Catches D_a/G with the wrong velocity margin or the wrong G."""
    y = _y(e=(0.03, -0.04, -0.12), ang=(0.1, 0.0, 0.0), eta=(0.2, -0.3, 1.5, 0.1, 0.2, 0.3))
    for axis in (0, 1, 2):
        assert float(d_over_g(y, axis, p, BAR)) == pytest.approx(_d_over_g_by_hand(y, axis, p), rel=1e-13)


def test_set_aside_zeroes_the_channels_across_the_axis_and_returns_their_part_of_L(p):
    """Catches set_aside zeroing the wrong channels, returning another part of L than theirs, or a c other than D/G of
    the zeroed state."""
    y = _y(e=(2e-3, -3e-3, -0.1), ang=(0.01, -0.02, 0.03), eta=(0.3, -0.2, 6.0, 0.1, -0.1, 0.2))
    y0, lateral, aside, c = set_aside(y, 2, p, BAR)
    want0 = np.asarray(y).copy()
    want0[LAT] = 0.0
    np.testing.assert_array_equal(np.asarray(y0), want0)
    np.testing.assert_array_equal(np.asarray(lateral), np.asarray(y) - want0)
    L = lambda z: float(barrier_lyapunov(jnp.asarray(z), p))  # noqa: E731
    assert float(aside) == pytest.approx(L(y) - L(want0), rel=1e-12) and float(aside) > 0
    # close to the two channels' energies (each with the other present: they differ by cross terms)
    assert float(aside) == pytest.approx(float(np.sum(mirror.lateral_energies(y, p))), rel=1e-3)
    assert float(c) == pytest.approx(_d_over_g_by_hand(want0, 2, p), rel=1e-13)
    y0, lateral, aside, c = set_aside(y, 0, p, BAR)  # along x: y, z channels set aside
    assert np.asarray(y0)[[1, 2, 7, 8]].tolist() == [0.0] * 4 and float(np.asarray(y0)[0]) == 2e-3
    assert float(c) == pytest.approx(_d_over_g_by_hand(np.asarray(y0), 0, p), rel=1e-13)


def _exit_state():
    """Leaving the ball upwards with the lateral channels held at zero, the attitude drifted."""
    return _y(e=(0.0, 0.0, 0.0999), ang=(0.2, -0.15, 0.3), eta=(0.0, 0.0, 5.5, 0.4, -0.3, 0.2))


def test_put_back_is_the_scaled_time_reversal_image_carrying_the_part(p):
    """Catches put_back giving other than a scaled time-reversal image, or one that does not carry the part set
    aside."""
    y = _y(e=(2e-3, -3e-3, -0.1), ang=(0.01, -0.02, 0.03), eta=(0.3, -0.2, 6.0, 0.1, -0.1, 0.2))
    _, lateral, aside, _ = set_aside(y, 2, p, BAR)
    ye = _exit_state()
    out, carried = put_back(ye, lateral, aside, p, BAR)
    delta = np.asarray(out) - np.asarray(ye)
    image = np.asarray(lateral) * np.r_[np.ones(6), -np.ones(6)]
    scale = delta[0] / image[0]
    assert abs(scale - 1) > 1e-4  # the drift makes the bare image miss the part
    np.testing.assert_allclose(delta, scale * image, rtol=1e-14, atol=0)
    assert bool(carried)
    got = float(barrier_lyapunov(out, p) - barrier_lyapunov(ye, p))
    assert got == pytest.approx(float(aside), rel=1e-12)


def test_put_back_on_a_quadratic_energy_and_where_nothing_can_be_carried(p):
    """Catches a wrong scale on a quadratic energy, and "carried" said where there is no image or no positive part (or
    not said where nothing was set aside).

    L = Σ w_i y_i²: the part of L of the image scaled by s is s²·Σ w_i image_i², so the scale is
    sqrt(aside / that) exactly; nothing to put back is carried only where nothing was set aside."""
    w = jnp.arange(1.0, 13.0)
    form = _identity_form(lambda y, params: jnp.sum(w * y * y))
    lateral = jnp.zeros(12).at[0].set(0.5).at[6].set(0.25)
    base = jnp.zeros(12).at[2].set(0.1)
    energy = 1.0 * 0.25 + 7.0 * 0.0625  # Σ w_i image_i²
    out, carried = put_back(base, lateral, 4.0 * energy, p, form)  # scale 2
    want = np.asarray(base + 2.0 * lateral * jnp.r_[jnp.ones(6), -jnp.ones(6)])
    np.testing.assert_allclose(np.asarray(out), want, rtol=1e-13)
    assert bool(carried)
    out, carried = put_back(base, lateral, 0.25 * energy, p, form)  # scale 1/2 (below 1)
    np.testing.assert_allclose(np.asarray(out)[[0, 6]], [0.25, -0.125], rtol=1e-13)
    assert bool(carried)
    out, carried = put_back(base, jnp.zeros(12), 1.0, p, form)  # a part set aside, but no image
    assert not bool(carried) and np.array_equal(np.asarray(out), np.asarray(base))
    out, carried = put_back(base, lateral, -1.0, p, form)  # a negative part: the bare image, not carried
    assert not bool(carried)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(base + lateral * jnp.r_[jnp.ones(6), -jnp.ones(6)]))
    out, carried = put_back(base, lateral, 0.0, p, form)  # nothing set aside: the bare image, not carried
    assert not bool(carried)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(base + lateral * jnp.r_[jnp.ones(6), -jnp.ones(6)]))
    zero = _identity_form(lambda y, params: 0.0 * jnp.sum(y))
    out, carried = put_back(jnp.zeros(12), jnp.zeros(12), 0.0, p, zero)  # nothing set aside, nothing back
    assert bool(carried) and np.array_equal(np.asarray(out), np.zeros(12))


def test_put_back_falls_back_to_the_bare_image(p):
    """Catches put_back returning a scaled image where the energy cannot be evaluated, or calling the bare image
    carried."""
    w = jnp.arange(1.0, 13.0)
    lateral = jnp.zeros(12).at[0].set(0.5).at[6].set(0.25)
    # an energy that cannot be evaluated at the scale found (NaN past y_0 = 0.75; scale 2 is needed):
    # the bare image is put back, and it does not carry the part
    nan_past = _identity_form(lambda y, params: jnp.where(y[0] > 0.75, jnp.nan, jnp.sum(w * y * y)))
    energy = 1.0 * 0.25 + 7.0 * 0.0625
    out, carried = put_back(jnp.zeros(12), lateral, 4.0 * energy, p, nan_past)
    assert not bool(carried)
    np.testing.assert_array_equal(np.asarray(out)[[0, 6]], [0.5, -0.25])


@pytest.mark.parametrize("excess, carried", [(2.5e-6, True), (4e-6, False)])
def test_put_back_energy_tolerance(p, excess, carried):
    """Catches an exit called carried beyond ENERGY_RTOL·|aside| + 1e-12·|L|, or not carried within it.

    An energy in which any nonzero image carries the same c (so the scale stays at its first guess):
    the exit is carried where |c − aside| ≤ ENERGY_RTOL·|aside| + 1e-12·|L| — 3e-6 at aside = 2,
    L = 1e6."""
    assert mirror.ENERGY_RTOL == 1e-6
    K, aside = 1e6, 2.0
    form = _identity_form(lambda y, params: K + (aside + excess) * (y[6] != 0))
    lateral = jnp.zeros(12).at[0].set(0.5).at[6].set(0.25)
    out, got = put_back(jnp.zeros(12), lateral, aside, p, form)
    assert bool(got) is carried
    assert float(np.asarray(out)[0]) == pytest.approx(0.5 * np.sqrt(aside / (aside + excess)), rel=1e-9)


def test_put_back_refines_a_first_guess_that_is_off(p):
    """Catches put_back stopping at its first guess instead of refining it to the root.

    L = Σ w_i y_i² + c·y_0: the part the image carries at scale s is q s² + 0.5 c s (q = Σ w_i image_i²),
    so the first guess sqrt(aside/(f(1) + aside)) is not its root; the secant must reach the root of the
    quadratic."""
    w = jnp.arange(1.0, 13.0)
    c = 0.3
    form = _identity_form(lambda y, params: jnp.sum(w * y * y) + c * y[0])
    lateral = jnp.zeros(12).at[0].set(0.5).at[6].set(0.25)
    base = jnp.zeros(12)
    q = 1.0 * 0.25 + 7.0 * 0.0625  # the quadratic coefficient in s; the linear one is c·0.5
    for aside in (0.2, 2.0, 9.0):
        s = (-c * 0.5 + np.sqrt((c * 0.5) ** 2 + 4 * q * aside)) / (2 * q)
        out, carried = put_back(base, lateral, aside, p, form)
        assert bool(carried)
        assert float(np.asarray(out)[0]) == pytest.approx(0.5 * s, rel=1e-10), aside


# --- crossing._MirrorModel ------------------------------------------------------------------------


def _model(p):
    return _MirrorModel(p, BAR, R)


def test_initial_state_and_record(p):
    """Catches an initial model state or record of the wrong shape, dtype or value (inside, a count, a first time other
    than inf)."""
    m, rec = _model(p).initial(_y(), 6)
    assert all(isinstance(v, jax.Array) and v.shape == () for v in m if v is not m.lateral)  # a loop carry
    assert not bool(m.inside) and m.inside.dtype == bool and int(m.axis) == 2 and int(m.event) == 0
    assert np.array_equal(np.asarray(m.lateral), np.zeros(12)) and np.asarray(m.lateral).dtype == np.float64
    (aside, inside), count, first, asym = rec
    assert np.array_equal(np.asarray(aside), np.zeros(6)) and np.asarray(aside).dtype == np.float64
    assert np.asarray(inside).dtype == bool and not np.any(np.asarray(inside)) and inside.shape == (6,)
    assert int(count) == 0 and float(first) == np.inf and not bool(asym)


def _ball(p, **kw):
    m, _ = _model(p).initial(_y(), 6)
    return m._replace(**{k: jnp.asarray(v) for k, v in kw.items()})


def _rec(aside=(0.0,) * 6, inside=(False,) * 6, count=0, first=np.inf, asym=False):
    return (jnp.asarray(aside, float), jnp.asarray(inside)), jnp.asarray(count), jnp.asarray(first), jnp.asarray(asym)


def _unpack(rec):
    (aside, inside), count, first, asym = rec
    return np.asarray(aside).tolist(), np.asarray(inside).tolist(), int(count), float(first), bool(asym)


def test_record_marks_the_saves_made_inside_a_ball(p):
    """Catches the record marking saves not made in this pass, or saves made outside a ball."""
    model = _model(p)
    rec = _rec(aside=(9.0, 0, 0, 0, 0, 0), inside=(True, False, False, False, False, False), count=2, first=0.5)
    inside_ball = _ball(p, inside=True, aside=2.5)
    got = _unpack(model.record(rec, inside_ball, 2, 4))  # saves 2, 3 made in this pass
    assert got == ([9.0, 0, 2.5, 2.5, 0, 0], [True, False, True, True, False, False], 2, 0.5, False)
    got = _unpack(model.record(rec, inside_ball, 3, 3))  # no save made
    assert got == _unpack(rec)
    got = _unpack(model.record(rec, _ball(p, inside=False, aside=2.5), 2, 4))  # outside: nothing marked
    assert got == _unpack(rec)


def test_time_to_exit(p):
    """Catches a wrong time to exit, one not 0 past the exit distance, or a finite one outside a ball, moving in, or at
    rest."""
    model = _model(p)
    y = _y(e=(0.0, 0.0, 0.05), eta=(0, 0, 0.5, 0, 0, 0))  # moving out along +z at 1.3·tanh(0.5) = 0.6 m/s
    rate = 1.3 * np.tanh(0.5)
    inside = _ball(p, inside=True, r_in=0.0999)
    assert float(model.time_to_exit(y, inside)) == pytest.approx((0.0999 - 0.05) / rate, rel=1e-13)
    assert float(model.time_to_exit(y.at[2].set(0.2), inside)) == 0.0  # already past the exit distance
    assert float(model.time_to_exit(y, _ball(p, inside=False, r_in=0.0999))) == np.inf
    assert float(model.time_to_exit(y.at[8].set(-5.5), inside)) == np.inf  # moving in
    assert float(model.time_to_exit(y.at[2].set(0.2).at[8].set(0.0), inside)) == np.inf  # not moving


def test_detect_entry_and_exit_at_their_boundaries(p):
    """Catches an entry or exit detected one ulp off its boundary, on a rejected step, from on the sphere, below the
    speed bound, with a wide offset, or twice."""
    model = _model(p)
    out, ok = jnp.asarray(True), jnp.asarray(True)
    y0 = _y(e=(0.0, 0.0, -0.25))
    y1 = _y(e=(0.0, 0.0, -R))  # exactly on the sphere
    m = _ball(p, inside=False, r_in=0.5, c_in=3.0, i_in=4)
    got = model.detect(m, y0, y1, ok)
    assert int(got.event) == 1
    for f in ("inside", "axis", "r_in", "c_in", "i_in"):
        assert np.array_equal(np.asarray(getattr(got, f)), np.asarray(getattr(m, f))), f
    assert int(model.detect(m, y0, y1, ~ok).event) == 0  # a rejected step enters nothing
    assert int(model.detect(m, y1, y1.at[2].set(-0.1), out).event) == 0  # started on the sphere: not from outside
    assert int(model.detect(m, y0, y1.at[2].set(np.nextafter(-R, -1.0)), out).event) == 0
    assert int(model.detect(m, y0, y1.at[8].set(1.0), out).event) == 0  # below the speed bound
    # inside the ball (|e| = 0.1217, 0.1204), the offset across z 0.02 > 0.1 R, 0.01 < 0.1 R
    assert int(model.detect(m, y0, y1.at[0].set(0.02).at[2].set(-0.12), out).event) == 0
    assert int(model.detect(m, y0, y1.at[0].set(0.01).at[2].set(-0.12), out).event) == 1
    inside = _ball(p, inside=True, r_in=0.0999)
    assert int(model.detect(inside, y0, y1, out).event) == 0  # already inside: no second entry
    eta = (0.0, 0.0, 0.5, 0.0, 0.0, 0.0)  # out at exactly r_in, moving up at 0.6 m/s
    a, b = _y(e=(0.0, 0.0, 0.05), eta=eta), _y(e=(0.0, 0.0, 0.0999), eta=eta)
    assert int(model.detect(inside, a, b, out).event) == 2
    assert int(model.detect(inside, a, b, ~ok).event) == 0
    assert int(model.detect(inside, a, b.at[2].set(np.nextafter(0.0999, 0.0)), out).event) == 0
    assert int(model.detect(inside, a, b.at[8].set(-6.0), out).event) == 0  # moving back in
    assert int(model.detect(inside, a, b.at[8].set(0.0), out).event) == 0  # at rest on the exit distance
    assert int(model.detect(_ball(p, inside=False, r_in=0.0999), a, b, out).event) == 0


def _recording_field(z, inside, axis):
    """Stands for crossing.solve's field: says which state, `inside` flag and axis it was asked for."""
    return z * jnp.where(inside, 2.0, 3.0) + axis, jnp.where(inside, 0.25, 0.5)


def _entry_state():
    return _y(e=(2e-3, -3e-3, -0.1), ang=(0.01, -0.02, 0.03), eta=(0.05, -0.04, 6.0, 0.1, -0.1, 0.2))


def test_switch_on_entry_sets_the_lateral_part_aside(p):
    """Catches an entry that zeroes the wrong channels, keeps the full field, stores the wrong ball (axis, r_in, aside,
    c_in, i_in), or miscounts the entry."""
    model = _model(p)
    y = _entry_state()
    f, k = jnp.ones(12), jnp.asarray(0.7)
    m = _ball(p, event=1, axis=0, r_in=0.5, c_in=3.0, i_in=1)  # axis 0: a previous ball's, not this one's
    rec = _rec(inside=(True, False, False, False, False, False), count=1, first=0.5)
    y2, f2, k2, m2, rec2 = model.switch(y, f, k, 0.9, m, rec, _recording_field, 3)
    want = np.asarray(y).copy()
    want[LAT] = 0.0
    np.testing.assert_array_equal(np.asarray(y2), want)
    np.testing.assert_allclose(np.asarray(f2), want * 2.0 + 2.0, rtol=1e-15)  # the field inside, along z
    assert float(k2) == 0.25
    L = lambda z: float(barrier_lyapunov(jnp.asarray(z), p))  # noqa: E731
    assert bool(m2.inside) and int(m2.axis) == 2 and int(m2.event) == 0 and int(m2.i_in) == 3
    np.testing.assert_array_equal(np.asarray(m2.lateral), np.asarray(y) - want)
    assert float(m2.r_in) == 0.1  # the zeroed state's distance
    assert float(m2.aside) == pytest.approx(L(y) - L(want), rel=1e-12)
    assert float(m2.c_in) == pytest.approx(_d_over_g_by_hand(want, 2, p), rel=1e-13)
    assert _unpack(rec2) == ([0.0] * 6, [True] + [False] * 5, 2, 0.5, False)  # counted; first stays 0.5
    _, _, _, _, rec3 = model.switch(y, f, k, 0.9, m, _rec(), _recording_field, 3)
    assert _unpack(rec3)[2:4] == (1, 0.9)  # the first entry's time


def test_switch_declines_a_wide_swing(p):
    """Catches an entry modelled although its lateral part can reach an offset over 0.1 R.

    An entry whose lateral part can reach an offset > 0.1 R is not modelled: the state and the ball
    are left as they were (the full loop goes on)."""
    model = _model(p)
    y = _entry_state().at[6].set(1.2).at[7].set(-0.9)
    assert float(across_amplitude(y, set_aside(y, 2, p, BAR)[2], p, BAR)) > APPROACH_RTOL * R
    f, k = jnp.ones(12), jnp.asarray(0.7)
    m = _ball(p, event=1, r_in=0.5, aside=0.0, c_in=3.0, i_in=1, lateral=jnp.full(12, 0.125))
    y2, f2, k2, m2, rec2 = model.switch(y, f, k, 0.9, m, _rec(), _recording_field, 3)
    np.testing.assert_array_equal(np.asarray(y2), np.asarray(y))
    np.testing.assert_allclose(np.asarray(f2), np.asarray(y) * 3.0 + 2.0, rtol=1e-15)  # the full field
    assert float(k2) == 0.5
    assert not bool(m2.inside) and int(m2.event) == 0 and int(m2.i_in) == 1 and int(m2.axis) == 2
    assert float(m2.r_in) == 0.5 and float(m2.c_in) == 3.0 and float(m2.aside) == 0.0
    np.testing.assert_array_equal(np.asarray(m2.lateral), np.full(12, 0.125))
    assert _unpack(rec2) == _unpack(_rec())


def test_switch_takes_a_swing_that_reaches_exactly_a_tenth_of_the_radius(p):
    """Catches ">=" for ">" at the wide-swing edge: a swing reaching exactly 0.1 R declined.

    A form in which B = 9 exactly (each ξ_i/S_i, γ_j/D_j is 1) and the part set aside is exactly the
    L = a·η_v² chosen: sqrt(2a/12) = 0.1 R to the last bit for a = 6 (0.1 R)², and one ulp more is wide."""
    edge = APPROACH_RTOL * R
    a = 6.0 * edge * edge
    assert np.sqrt(2.0 * a / 12.0) == edge and np.sqrt(2.0 * np.nextafter(a, 1.0) / 12.0) > edge
    gains = jnp.concatenate([p.gains.xi, p.gains.gamma])
    y = _y(e=(0.0, 0.0, -0.1), eta=(1.0, 0.0, 6.0, 0.0, 0.0, 0.0))
    for part, entered in [(a, True), (np.nextafter(a, 1.0), False)]:
        form = SimpleNamespace(
            position_error=lambda z, params: z[0:3],
            from_internal=lambda z, params: z,
            margins=lambda z, params: gains,
            lyapunov=lambda z, params, part=part: part * z[6] ** 2,
        )
        model = _MirrorModel(p, form, R)
        *_, m2, rec2 = model.switch(y, jnp.ones(12), 0.7, 0.9, _ball(p, event=1), _rec(), _recording_field, 3)
        assert bool(m2.inside) is entered and _unpack(rec2)[2] == int(entered)
        if entered:
            assert float(m2.aside) == part


def _inside_ball(p, i_in=2, c_factor=1.0):
    y = _entry_state()
    y0, lateral, aside, _ = set_aside(y, 2, p, BAR)
    c = _d_over_g_by_hand(_exit_state(), 2, p) * c_factor
    return _ball(p, inside=True, event=2, lateral=lateral, r_in=0.0999, aside=aside, c_in=c, i_in=i_in)


def test_switch_on_exit_puts_the_part_back(p):
    """Catches an exit that does not put the part back, keeps the field used inside, or leaves the ball or record
    wrong."""
    model = _model(p)
    ye = _exit_state()
    f, k = jnp.ones(12), jnp.asarray(0.7)
    m = _inside_ball(p, i_in=2)
    y2, f2, k2, m2, rec2 = model.switch(ye, f, k, 1.1, m, _rec(count=1, first=0.9), _recording_field, 4)
    want, carried = put_back(ye, m.lateral, m.aside, p, BAR)
    assert bool(carried)
    np.testing.assert_array_equal(np.asarray(y2), np.asarray(want))
    assert float(barrier_lyapunov(y2, p) - barrier_lyapunov(ye, p)) == pytest.approx(float(m.aside), rel=1e-12)
    np.testing.assert_allclose(np.asarray(f2), np.asarray(want) * 3.0 + 2.0, rtol=1e-15)  # the full field again
    assert float(k2) == 0.5
    assert not bool(m2.inside) and int(m2.event) == 0 and float(m2.aside) == 0.0
    assert float(m2.r_in) == 0.0999 and float(m2.c_in) == float(m.c_in) and int(m2.i_in) == 2 and int(m2.axis) == 2
    np.testing.assert_array_equal(np.asarray(m2.lateral), np.asarray(m.lateral))
    assert _unpack(rec2) == ([0.0] * 6, [False] * 6, 1, 0.9, False)  # saves made since the entry: no mark


def test_switch_on_exit_marks_a_ball_passed_between_two_saves(p):
    """Catches an exit that does not mark the next save as the first after a ball."""
    model = _model(p)
    ye = _exit_state()
    for i_next in (3, 5):
        m = _inside_ball(p, i_in=i_next)
        rec = _rec(inside=(True, False, False, False, False, False))
        *_, rec2 = model.switch(ye, jnp.ones(12), 0.7, 1.1, m, rec, _recording_field, i_next)
        want = [True] + [False] * 5
        want[i_next] = True
        assert _unpack(rec2)[1] == want, i_next


@pytest.mark.parametrize("c_factor, broken", [(1.0, False), (1 / 1.005, False), (1 / 1.02, True), (1 / 0.98, True)])
def test_switch_on_exit_checks_the_premise(p, c_factor, broken):
    """Catches a premise check with the wrong tolerance or side, or an asymmetric record that resets.

    D_z/G at the exit against its entry value: 0.5 % off is within PREMISE_RTOL (1 %), 2 % either
    way is not, and the run's record says so (asymmetric)."""
    assert PREMISE_RTOL == 0.01
    model = _model(p)
    m = _inside_ball(p, c_factor=c_factor)
    *_, rec2 = model.switch(_exit_state(), jnp.ones(12), 0.7, 1.1, m, _rec(), _recording_field, 4)
    assert _unpack(rec2)[4] is broken
    *_, rec3 = model.switch(_exit_state(), jnp.ones(12), 0.7, 1.1, m, _rec(asym=True), _recording_field, 4)
    assert _unpack(rec3)[4] is True  # once broken, the record stays so


def test_switch_on_exit_that_cannot_carry_the_part_breaks_the_premise(p):
    """Catches an exit that cannot carry the part yet keeps the premise, or changes the state."""
    model = _model(p)
    m = _inside_ball(p)._replace(lateral=jnp.zeros(12))  # no image to scale
    y2, *_, rec2 = model.switch(_exit_state(), jnp.ones(12), 0.7, 1.1, m, _rec(), _recording_field, 4)
    assert _unpack(rec2)[4] is True
    np.testing.assert_array_equal(np.asarray(y2), np.asarray(_exit_state()))


def test_switch_does_nothing_without_an_event_or_after_the_last_save(p):
    """Catches a switch that changes the state, field, ball or record without an event or after the last save."""
    model = _model(p)
    y, f, k = _entry_state(), jnp.arange(12.0), jnp.asarray(0.7)
    rec = _rec(count=1, first=0.5)
    for m, i_next in [(_ball(p, event=0, r_in=0.3), 3), (_ball(p, event=1, r_in=0.3), 6), (_inside_ball(p), 6)]:
        y2, f2, k2, m2, rec2 = model.switch(y, f, k, 0.9, m, rec, _recording_field, i_next)
        assert np.array_equal(np.asarray(y2), np.asarray(y)) and np.array_equal(np.asarray(f2), np.arange(12.0))
        assert float(k2) == pytest.approx(0.7) and int(m2.event) == 0
        assert bool(m2.inside) == bool(m.inside) and float(m2.r_in) == float(m.r_in)
        assert _unpack(rec2) == _unpack(rec)


def test_result_says_whether_the_run_ends_inside_a_ball(p):
    """Catches inside_end read from the record's last entry instead of the model's status.

    ``inside_end`` is the model's status after the last step (nothing is switched after the last save),
    not the record's last entry, which also marks a ball passed between the last two saves."""
    model = _model(p)
    rec = _rec(aside=(0, 0, 0, 0, 1.5, 1.5), inside=(False,) * 4 + (True, True), count=2, first=0.9, asym=True)
    for m_inside, last in [(True, True), (False, True), (True, False), (False, False)]:
        r = rec[0][1].at[-1].set(last)
        aside, inside, passages = model.result(_ball(p, inside=m_inside), ((rec[0][0], r), *rec[1:]))
        assert isinstance(passages, Passages)
        assert np.asarray(aside).tolist() == [0, 0, 0, 0, 1.5, 1.5]
        assert np.asarray(inside).tolist() == [False] * 4 + [True, last]
        assert (int(passages.count), float(passages.first), bool(passages.asymmetric)) == (2, 0.9, True)
        assert bool(passages.inside_end) is m_inside, (m_inside, last)


def test_a_ball_passed_between_the_last_two_saves_does_not_end_the_run_inside(p):
    """Catches a run said to end inside a ball passed between its last two saves (a converged run made unresolved).

    n_save = 2: a ball entered and left between t0 and t1; the last save (outside) is marked as the
    first after a ball, but the run did not end inside one."""
    model = _model(p)
    y_in = jnp.zeros(12).at[0].set(1e-3).at[2].set(-0.1).at[6].set(0.05).at[8].set(6.0)  # entering at 1 m/s
    m, rec = model.initial(y_in, 2)
    field = lambda z, inside, axis: (z, jnp.ones(()))  # noqa: E731
    y, _, _, m, rec = model.switch(y_in, y_in, 1.0, 0.9, m._replace(event=jnp.asarray(1)), rec, field, 1)
    assert bool(m.inside)
    y_out = y.at[2].set(0.1)  # left on the other side, before the last save time
    y, _, _, m, rec = model.switch(y_out, y_out, 1.0, 1.1, m._replace(event=jnp.asarray(2)), rec, field, 1)
    rec = model.record(rec, m, 1, 2)  # the last save, made outside the ball
    _, inside, passages = model.result(m, rec)
    assert not bool(m.inside) and bool(inside[-1])  # marked: the first saved time after a ball
    assert not bool(passages.inside_end)


# --- simulate.label_solution: the model's record in the Trajectory ---------------------------------


def _label(p, ys, mirrored, result=0, n_valid=5):
    s = lb.Settings(lateral="mirror", n_save=5)
    ts = jnp.linspace(0.0, 1.0, 5)
    ts_saved = jnp.where(jnp.arange(5) < n_valid, ts, jnp.inf)
    return label_solution(
        ts, ts_saved, ys, ts[n_valid - 1], ys[n_valid - 1], jnp.asarray(result), (5, 5, 0), p, s, mirrored=mirrored
    )


def test_label_solution_adds_the_part_and_reports_the_passages():
    """Catches L without the part set aside added back, modelled marks past the stop, wrong modelled_from or n_modelled,
    or a rising part not labelled lyapunov_increase."""
    p = lb.scenario(1).params
    ys = jnp.zeros((5, 12)).at[:, 2].set(jnp.linspace(-0.5, -0.1, 5)).at[:, 8].set(6.0)  # rising at the bound
    aside = jnp.asarray([3.0, 2.0, 1.0, 0.5, 0.25])
    inside = jnp.asarray([False, True, True, False, True])
    rec = (aside, inside, Passages(jnp.asarray(2), jnp.asarray(0.3), jnp.asarray(False), jnp.asarray(False)))
    plain = _label(p, ys, None, n_valid=4)
    assert plain.modelled.dtype == bool and not np.any(np.asarray(plain.modelled))
    assert np.isnan(float(plain.modelled_from)) and int(plain.n_modelled) == 0 and plain.n_modelled.dtype == jnp.int32
    tr = _label(p, ys, rec, n_valid=4)
    assert int(tr.outcome) == int(plain.outcome) == NOT_CONVERGED
    raw = np.asarray(plain.L)
    np.testing.assert_allclose(
        np.asarray(tr.L)[:4] - raw[:4], [3.0, 2.0, 1.0, 0.5], rtol=0, atol=1e-9 * np.nanmax(np.abs(raw))
    )
    assert np.isnan(np.asarray(tr.L)[4])
    assert np.asarray(tr.modelled).tolist() == [False, True, True, False, False]  # not past the stop
    assert float(tr.modelled_from) == 0.3 and int(tr.n_modelled) == 2 and tr.n_modelled.dtype == jnp.int32
    none = (
        aside * 0,
        inside & False,
        Passages(jnp.asarray(0), jnp.asarray(0.3), jnp.asarray(False), jnp.asarray(False)),
    )
    tr = _label(p, ys, none)
    assert np.isnan(float(tr.modelled_from)) and int(tr.n_modelled) == 0
    rising = (aside.at[4].set(10.0 * np.nanmax(np.abs(raw))), inside, rec[2])  # the part grows: L rises with it
    assert int(_label(p, ys, rising).outcome) == LYAPUNOV_INCREASE


def test_label_solution_keeps_labels_that_are_no_answer():
    """Catches the model's doubt overriding a label that is no answer (max_steps), or changing a label it does not
    doubt.

    An asymmetric passage or an end inside a ball only doubts converged / not_converged."""
    p = lb.scenario(1).params
    ys = jnp.zeros((5, 12)).at[:, 2].set(jnp.linspace(-0.5, -0.1, 5)).at[:, 8].set(6.0)
    for asym, end in [(True, False), (False, True), (True, True)]:
        rec = (jnp.zeros(5), jnp.zeros(5, bool), Passages(jnp.asarray(1), jnp.asarray(0.3), asym, end))
        max_steps = _label(p, ys, rec, result=MAX_STEPS_REACHED)
        assert int(max_steps.outcome) == MAX_STEPS, (asym, end)
        assert int(_label(p, ys, rec).outcome) == (UNRESOLVED if asym else NOT_CONVERGED), (asym, end)
    at_rest = jnp.zeros((5, 12)).at[:, 2].set(jnp.linspace(1e-3, 1e-4, 5))
    rec = (jnp.zeros(5), jnp.zeros(5, bool), Passages(jnp.asarray(1), jnp.asarray(0.3), False, False))
    assert int(_label(p, at_rest, rec).outcome) == CONVERGED


# --- one short run through the ball: the traced path (crossing.solve's loop) ------------------------


def test_a_short_run_through_the_ball():
    """Catches the traced model entering or leaving the ball at the wrong time, modelling the wrong saves, or L without
    the part set aside.

    Table 1, 1 m below the target at the speed bound, lateral offsets 1e-5 m, −2e-5 m (a small relay:
    ≈ 8e4 steps to 1.2 s): one ball, entered at |e| = 0.1 m (t = 0.9 s) and left at 0.1 m on the other
    side (t ≈ 1.1 s); the saves at 1.0 and 1.1 s are inside with the lateral part set aside, and L
    carries that part there (≈ the lateral energy 3e-7 s before the entry)."""
    p = lb.scenario(1).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([1e-5, -2e-5, -1.0])
    x0[8] = 1.0 - 1e-13
    tr = lb.simulate(x0, p, 1.2, lateral="mirror", n_save=13, max_steps=400_000, settings=lb.Settings())
    assert tr.label == "not_converged" and int(tr.n_modelled) == 1 and float(tr.max_L_rise) == 0.0
    assert float(tr.modelled_from) == pytest.approx(0.9, abs=1e-6)
    assert int(tr.num_steps) < 150_000, int(tr.num_steps)  # measured 81 350
    assert np.asarray(tr.modelled).nonzero()[0].tolist() == [10, 11]
    ys = np.asarray(tr.ys)
    assert np.all(ys[10:12][:, LAT] == 0.0) and np.all(ys[12, LAT] != 0.0) and np.all(ys[9, LAT] != 0.0)
    np.testing.assert_allclose(ys[:, 2], np.linspace(-1.0, 0.2, 13), rtol=0, atol=1e-9)  # u at its bound
    raw = np.asarray(jax.vmap(barrier_lyapunov, (0, None))(jnp.asarray(ys), p))
    aside = np.asarray(tr.L) - raw
    before = float(np.sum(mirror.lateral_energies(jnp.asarray(ys[9]), p)))
    assert aside[10] == pytest.approx(before, rel=0.02) and aside[11] == pytest.approx(aside[10], rel=1e-6)
    assert np.all(np.abs(aside[[0, 9, 12]]) < 1e-6)


def test_a_ball_between_the_only_two_saves_through_the_solver():
    """Catches crossing.solve saying a run ends inside a ball passed between its only two saves.

    The traced path of the fix above: the 1 m start saved at t0 and t1 = 1.2 s only; the ball
    (0.9–1.1 s) lies between them, so the last save is marked as the first after a ball, and the run
    did not end inside one."""
    p = lb.scenario(1).params
    x0 = np.zeros(12)
    x0[0:3] = np.asarray(p.target.tau) + np.array([1e-5, -2e-5, -1.0])
    x0[8] = 1.0 - 1e-13
    form = FORMULATIONS["barrier"]
    out = crossing.solve(
        form.to_internal(jnp.asarray(x0), p),
        p,
        form,
        jnp.array([0.0, 1.2]),
        rtol=1e-8,
        atol=1e-10,
        max_steps=400_000,
        mirror_radius=0.1,
    )
    code, (_, inside, passages) = out[4], out[6]
    assert int(code) == 0 and int(passages.count) == 1
    assert np.asarray(inside).tolist() == [False, True]
    assert not bool(passages.inside_end)
