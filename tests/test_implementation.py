"""The implemented loop (issue 36, items 1–2): lb.Implementation, the eq. (4) rotor map and limits
(lbcs_jax.rotors), and the sampled-data simulation (lbcs_jax.sampled). Each test says which wrong answer
it catches; the planted-bug tests show that two of them do fail on the bug they are about.

Runtime: a handful of compilations (one per loop structure), runs of at most 1 s simulated time."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax import rotors, sampled
from lbcs_jax.controller import controls
from lbcs_jax.implementation import Implementation
from lbcs_jax.sampled import CONSTRAINT_NAMES, plant_params, simulate_implemented

P = lb.scenario(1).params
S = lb.Settings(n_save=11)
# continuous reference and the delegated ideal run share these settings (one compilation)
CONTINUOUS = lb.Settings(formulation="natural", solver="tsit5", rtol=1e-12, atol=1e-14, n_save=11)
BENIGN = np.array([0.5, -0.3, 84.0, 0.1, -0.1, 0.05, 0.1, 0.0, 0.2, 0.0, 0.0, 0.0])
HOVER = np.zeros(12)
HOVER[2] = 85.0  # at the target, level, at rest
KF, KM = float(P.physical.k_F), float(P.physical.k_M)


@pytest.fixture(scope="module")
def continuous():
    return lb.simulate(BENIGN, P, 1.0, settings=CONTINUOUS)


# ---------------------------------------------------------------- Implementation


def test_implementation_defaults_are_the_ideal_loop_and_it_validates_itself():
    """Catches: a default that switches an effect on (the ideal loop would no longer be the paper's), a
    bad value accepted silently, an error message that does not name the field, a long repr."""
    imp = Implementation()
    assert imp.is_ideal() and imp.effects() == () and repr(imp) == "Implementation(ideal)"
    j = Implementation(control_rate_hz=500, thrust_to_weight=2, wind=(2, 0, 0))
    assert j.effects() == ("control_rate_hz", "thrust_to_weight", "wind")
    assert repr(j) == "Implementation(control_rate_hz=500, thrust_to_weight=2, wind=(2, 0, 0))"
    assert j._replace(control_rate_hz=None, thrust_to_weight=None, wind=(0, 0, 0)).is_ideal()
    for bad, field in [
        (dict(control_rate_hz=0), "control_rate_hz"),
        (dict(delay_periods=2), "delay_periods"),
        (dict(thrust_to_weight=-1), "thrust_to_weight"),
        (dict(inertia_factor=(1, 1)), "inertia_factor"),
        (dict(kappa_factor=(-1,) * 6), "kappa_factor"),
        (dict(wind=(np.inf, 0, 0)), "wind"),
        (dict(noise_std=(0.1,) * 11), "noise_std"),
        (dict(seed=-1), "seed"),
        (dict(gust_bandwidth_hz=0), "gust_bandwidth_hz"),
        (dict(m_factor=np.float32(1.0)), "m_factor"),
    ]:
        with pytest.raises(ValueError, match=rf"implementation\.{field} ") as err:
            Implementation(**bad)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="unknown implementation field"):
        imp._replace(rate=1)
    with pytest.raises(ValueError, match="control_rate_hz=None"):
        simulate_implemented(HOVER, P, 1.0, implementation=Implementation(wind=(1, 0, 0)))


def test_implementation_is_a_pytree_that_jax_rebuilds_without_checks():
    """Catches: jax's tree rebuilds (in_axes specs, tracers, batches) running the user-facing checks and
    failing (a spec of zeros would be 'control_rate_hz must be > 0')."""
    j = Implementation(control_rate_hz=500, wind=(1, 2, 3))
    spec = jax.tree.map(lambda _: 0, j)
    assert isinstance(spec, Implementation) and spec.control_rate_hz == 0 and spec.thrust_to_weight is None
    assert np.asarray(jax.jit(lambda im: im.wind * 2)(j)).tolist() == [2, 4, 6]


def test_plant_params_scale_the_controller_params_by_the_mismatch_factors():
    """Catches: a factor applied to the wrong constant (e.g. I_y's to I_x) or to the controller's copy."""
    imp = Implementation(
        control_rate_hz=100, m_factor=1.1, inertia_factor=(0.9, 1.2, 1.3), l_factor=0.95, kappa_factor=(2,) * 6
    )
    pp = plant_params(P, imp).physical
    ph = P.physical
    np.testing.assert_allclose(
        [pp.m, pp.Ix, pp.Iy, pp.Iz, pp.l], [1.1 * ph.m, 0.9 * ph.Ix, 1.2 * ph.Iy, 1.3 * ph.Iz, 0.95 * ph.l]
    )
    np.testing.assert_allclose(pp.kappa, 2 * ph.kappa)
    assert pp.g == ph.g and float(P.physical.m) == 2.0


# ---------------------------------------------------------------- eq. (4) and the rotor limits


def test_eq4_map_and_inverse_round_trip():
    """Catches: a sign or rotor index wrong in the closed-form inverse of eq. (4) (the round trip and the
    matrix solve disagree), K_F and K_M swapped."""
    rng = np.random.default_rng(0)
    w2 = rng.uniform(0, 1e6, (50, 4))
    A = np.asarray(rotors.mixer(KF, KM))
    U = np.asarray(jax.vmap(rotors.inputs_from_omega2, (0, None, None))(w2, KF, KM))
    np.testing.assert_allclose(U, w2 @ A.T, rtol=1e-13, atol=1e-12)
    back = np.asarray(jax.vmap(rotors.omega2_from_inputs, (0, None, None))(U, KF, KM))
    np.testing.assert_allclose(back, w2, rtol=1e-9, atol=1e-6)
    U_any = rng.normal(0, 10, (50, 4))
    np.testing.assert_allclose(
        np.asarray(jax.vmap(rotors.omega2_from_inputs, (0, None, None))(U_any, KF, KM)),
        np.linalg.solve(A, U_any.T).T,
        rtol=1e-9,
        atol=1e-3,
    )
    # hover: four equal rotor speeds lift the weight (the K_F choice of docs/paper-notes.md)
    hover = rotors.omega2_from_inputs(jnp.array([2.0 * 9.8, 0.0, 0.0, 0.0]), KF, KM)
    np.testing.assert_allclose(np.sqrt(hover), np.sqrt(19.6 / 4 / KF) * np.ones(4), rtol=1e-12)


def _rotor_limit_failures(deliver) -> list[str]:
    """What goes wrong with ``deliver`` on commands that saturate: rotor speeds above Ω_max or below 0,
    clip flags that do not match, a delivered thrust off the commanded direction."""
    rng = np.random.default_rng(1)
    omax2 = float(rotors.omega_max_squared(2.0, 2.0, 9.8, KF))
    U = rng.normal(0, 1, (400, 6)) * np.array([30, 30, 30, 20, 20, 1.0])
    d = jax.vmap(deliver, (0, None, None, None))(jnp.asarray(U), KF, KM, omax2)
    w2, Ud, clipped = np.asarray(d.omega2), np.asarray(d.U), np.asarray(d.clipped)
    cmd = np.asarray(
        jax.vmap(rotors.omega2_from_inputs, (0, None, None))(
            jnp.concatenate([jnp.linalg.norm(U[:, :3], axis=1, keepdims=True), U[:, 3:]], axis=1), KF, KM
        )
    )
    found = []
    if not clipped.any(axis=0).all():
        found.append("the commands did not saturate every rotor")
    if (w2 > omax2 * (1 + 1e-12)).any():
        found.append(f"Ω² above Ω_max² for rotors {np.unique(np.nonzero(w2 > omax2 * (1 + 1e-12))[1])}")
    if (w2 < 0).any():
        found.append("Ω² < 0")
    if not np.array_equal(clipped, (cmd < 0) | (cmd > omax2)):
        found.append("clip flags disagree with the commanded Ω²")
    cross = np.cross(Ud[:, :3], U[:, :3])
    if not np.allclose(cross, 0, atol=1e-9 * np.max(np.abs(U))):
        found.append("delivered thrust is not along the commanded direction")
    if not np.allclose(Ud[:, 3], KF * (w2[:, 2] - w2[:, 0])):
        found.append("delivered U2 is not eq. (4) of the delivered speeds")
    return found


def test_with_saturation_active_the_delivered_rotor_speeds_never_exceed_omega_max():
    """Catches: a rotor whose clip is skipped, Ω² < 0 delivered, the thrust direction changed by the
    limits, delivered inputs not eq. (4) of the delivered speeds; and in a run with the rotors saturated
    throughout (T/W 0.5), a delivered Ω² above Ω_max²."""
    assert _rotor_limit_failures(rotors.deliver) == []
    r = simulate_implemented(
        HOVER, P, 0.1, implementation=Implementation(control_rate_hz=500, thrust_to_weight=0.5), settings=S
    )
    omax2 = float(rotors.omega_max_squared(0.5, 2.0, 9.8, KF))
    assert float(r.saturation_fraction) == 1.0 and np.all(np.asarray(r.rotor_saturation) == 1.0)
    assert np.all(np.asarray(r.max_omega2) <= omax2 * (1 + 1e-12))


def test_planted_clip_skipped_for_one_rotor_fails(monkeypatch):
    """The planted bug (rotor 3 never clipped) makes the rotor-limit check fail."""
    real = rotors._clip_omega2
    monkeypatch.setattr(rotors, "_clip_omega2", lambda w2, m: real(w2, m).at[2].set(w2[2]))
    assert any("above Ω_max²" in f for f in _rotor_limit_failures(rotors.deliver))


# ---------------------------------------------------------------- the sampled loop against the continuous one


def test_ideal_implementation_is_simulate_bit_for_bit(continuous):
    """Catches: the ideal loop going through the sampled engine (or anything else) instead of
    lb.simulate: its states would differ in the last bits."""
    r = simulate_implemented(BENIGN, P, 1.0, implementation=Implementation(), settings=CONTINUOUS)
    assert r.label == continuous.label
    np.testing.assert_array_equal(np.asarray(r.xs), np.asarray(continuous.xs))
    np.testing.assert_array_equal(np.asarray(r.L), np.asarray(continuous.L))
    assert np.asarray(r.x_end).tobytes() == np.asarray(continuous.x_end).tobytes()


RATES = (2000.0, 4000.0, 8000.0)


def _zoh_errors(continuous, **imp):
    """Largest |position or angle − continuous| at t = 1 s of the sampled loop at each of RATES."""
    out = []
    for f in RATES:
        r = simulate_implemented(BENIGN, P, 1.0, implementation=Implementation(control_rate_hz=f, **imp), settings=S)
        assert r.label == "not_converged" and float(r.t_end) == 1.0
        d = np.asarray(r.x_end) - np.asarray(continuous.x_end)
        out.append(float(np.max(np.abs(d[0:6]))))
    return np.array(out)


def _first_order(errors) -> list[str]:
    orders = np.log2(errors[:-1] / errors[1:])
    found = []
    if not np.all((orders > 0.85) & (orders < 1.15)):
        found.append(f"measured orders {orders} are not zero-order hold's 1")
    if not errors[0] > 1e-4:
        found.append(f"sampling at {RATES[0]} Hz changed the end state by only {errors[0]:.1e}: no hold")
    return found


def test_zoh_converges_to_the_continuous_loop_at_first_order(continuous):
    """As the rate doubles the error against the continuous closed loop halves: zero-order hold's first
    order in the period. Catches: an input not held (evaluated at the current state: error far smaller,
    not first order), a hold of the wrong sample (a constant offset, no convergence), a half-period
    error in the sample times. With a period of delay the error is about three times larger (the hold
    acts as a delay of half a period, plus one period): catches a delay that is not applied."""
    e0 = _zoh_errors(continuous)
    assert _first_order(e0) == []
    e1 = _zoh_errors(continuous, delay_periods=1)
    assert _first_order(e1) == []
    np.testing.assert_allclose(e1 / e0, 3.0, rtol=0.15)


def test_planted_hold_from_the_current_state_fails(monkeypatch, continuous):
    """The planted bug (the plant's input is eq. (30) at the current state, not the held sample) makes
    the first-order check fail."""

    def current(U_held, x_sampled, x_now):
        U = controls(x_now, P)
        return jnp.where(jnp.isfinite(U), U, U_held)

    monkeypatch.setattr(sampled, "_input_for_rhs", current)
    # a new function object: jax's trace cache would otherwise hand back the unpatched program
    fresh = jax.jit(
        lambda *a, **k: sampled.simulate_implemented_batchable(*a, **k),
        static_argnames=("settings", "method", "substeps", "noisy"),
    )
    monkeypatch.setattr(sampled, "_core_jit", fresh)
    assert _first_order(_zoh_errors(continuous)) != []


def test_far_rotor_limits_and_unit_mismatch_leave_the_sampled_loop_unchanged():
    """Ω_max far above need, mismatch factors 1, no disturbance: the same trajectory as without the rotor
    map (to rounding), no saturation. Catches: the rotor map distorting unsaturated commands (direction
    lost, U4 through the wrong constant, a spurious lower clip), a mismatch factor that is not 1 at 1."""
    base = Implementation(control_rate_hz=2000.0)
    a = simulate_implemented(BENIGN, P, 1.0, implementation=base, settings=S)
    b = simulate_implemented(BENIGN, P, 1.0, implementation=base._replace(thrust_to_weight=1e6), settings=S)
    assert float(b.saturation_fraction) == 0.0 and a.label == b.label
    np.testing.assert_allclose(np.asarray(b.xs), np.asarray(a.xs), rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- leaving D(L)


def _expected_crossing(force_per_mass, kappa, m, bound):
    """First time v(t) = bound for v̇ = a − κ v/m, v(0) = 0 (s)."""
    return -m / kappa * np.log(1 - kappa * bound / (m * force_per_mass))


@pytest.mark.parametrize(
    ("wind", "constraint", "rate"),
    [((0.0, 0.0, 0.0), "u", 0.5 * 9.8), ((40.0, 0.0, 0.0), "v", 20.0), ((0.0, -40.0, 0.0), "w", 20.0)],
)
def test_a_case_that_must_violate_is_labelled_at_the_right_time_and_constraint(wind, constraint, rate):
    """Hand-built: at the target, level and at rest, with rotors that lift half the weight
    (thrust-to-weight 0.5) every rotor saturates at every sample (eq. 30 asks for about the weight), so the
    torques delivered are zero, the attitude stays exactly level (U1x, U1y undefined: held at 0) and the
    vehicle sinks with u̇ = −g/2 − κ3 u/m; a side wind of 40 N pushes it sideways with v̇ = 20 − κ1 v/m,
    through its bound first. Both crossing times are analytic. Catches: the wrong constraint named (an index
    off by one), a crossing time off by a substep or a period, a run that goes on outside D(L), an excess
    that is not |state| − bound at the stop."""
    imp = Implementation(control_rate_hz=500, thrust_to_weight=0.5, wind=wind)
    r = simulate_implemented(HOVER, P, 1.0, implementation=imp, settings=S)
    k = CONSTRAINT_NAMES.index(constraint)
    t_exp = _expected_crossing(rate, float(P.physical.kappa[k - 3]), 2.0, 1.0)
    assert r.label == "violated"
    t, name, excess = r.violation
    assert name == constraint
    assert abs(t - t_exp) < 1e-6
    # the plant runs on under the held input to the next sample, then stops
    assert float(r.t_end) == pytest.approx(np.ceil(t_exp * 500) / 500, abs=1e-12)
    assert excess > 0 and excess == pytest.approx(abs(float(r.x_end[3 + k])) - 1.0, rel=1e-12)
    grid = np.arange(10) * 0.1  # saved every 0.1 s, then the stop
    np.testing.assert_array_equal(np.asarray(r.valid), np.r_[grid <= float(r.t_end), True])
    assert np.all(np.isnan(np.asarray(r.xs)[:-1][grid > float(r.t_end)]))
    assert int(r.n_held) == int(r.n_samples)  # level at every sample: U1x, U1y undefined, held


def test_a_case_that_must_not_violate_is_not():
    """At the target with rotors that lift 3× the weight, no wind: it stays (converged), never saturates.
    With 2 N of side wind and a 10 % heavier plant (rotors unlimited) over 0.5 s it holds, well inside
    D(L). Catches: a violation reported where none happened (e.g. from the noisy or held state, or a
    sign error in the excess)."""
    r = simulate_implemented(
        HOVER, P, 0.5, implementation=Implementation(control_rate_hz=500, thrust_to_weight=3.0), settings=S
    )
    assert r.label == "converged" and r.violation is None and float(r.saturation_fraction) == 0.0
    imp = Implementation(control_rate_hz=500, wind=(2.0, 0.0, 0.0), m_factor=1.1)
    r = simulate_implemented(HOVER, P, 0.5, implementation=imp, settings=S)
    assert r.label == "converged" and r.violation is None and int(r.violation_constraint) == -1
    assert float(r.min_margin) > 0.1 and np.all(np.asarray(r.valid))


# ---------------------------------------------------------------- disturbances, batches


def test_a_seeded_disturbance_reproduces_bit_for_bit():
    """Catches: gusts or noise drawn from a global or time-dependent state (two runs differ), a seed
    that is ignored (another seed gives the same run), gusts above the bandwidth or off their rms."""
    imp = Implementation(
        control_rate_hz=500,
        thrust_to_weight=3.0,
        gust_amplitude=2.0,
        gust_bandwidth_hz=5.0,
        noise_std=(1e-3,) * 12,
        seed=7,
    )
    a = simulate_implemented(HOVER, P, 0.5, implementation=imp, settings=S)
    b = simulate_implemented(HOVER, P, 0.5, implementation=imp, settings=S)
    c = simulate_implemented(HOVER, P, 0.5, implementation=imp._replace(seed=8), settings=S)
    assert np.asarray(a.xs).tobytes() == np.asarray(b.xs).tobytes()
    assert not np.array_equal(np.asarray(a.xs), np.asarray(c.xs))
    amp, freq, _ = sampled.gust_parameters(imp)
    assert np.all((np.asarray(freq) > 0) & (np.asarray(freq) <= 5.0))
    ts = jnp.linspace(0.0, 200.0, 20001)
    rms = np.sqrt(np.mean(np.asarray(jax.vmap(sampled.gust_force, (0, None))(ts, (amp, freq, _))) ** 2, axis=0))
    np.testing.assert_allclose(rms, 2.0, rtol=0.25)


def test_a_noise_free_run_leaves_the_draw_out_and_gives_the_same_run():
    """``noisy=False`` (what simulate_implemented and the sweeps set for ``noise_std`` zero) leaves the draw
    out of the program and gives the drawing program's run to rounding. Catches: a noisy implementation
    flown without its noise (``is_noisy`` wrong, so the switch would silently drop it), or the switch
    changing the run beyond rounding."""
    assert not sampled.is_noisy(Implementation(control_rate_hz=500))
    assert sampled.is_noisy(Implementation(control_rate_hz=500, noise_std=(0.0,) * 11 + (1e-3,)))
    batch = jax.tree.map(
        lambda *a: np.stack(a),
        Implementation(control_rate_hz=500),
        Implementation(control_rate_hz=500, noise_std=(1e-3,) * 12),
    )
    assert sampled.is_noisy(batch)
    imp = Implementation(control_rate_hz=500, thrust_to_weight=3.0, wind=(1.0, 0, 0))
    every = sampled.grid(0.5, 500.0, S.n_save)
    x0 = HOVER + np.r_[np.zeros(3), 0.01, -0.01, 0.0, np.zeros(6)]
    runs = [
        jax.jit(lambda x, n=n: sampled.simulate_implemented_batchable(x, P, 0.5, imp, every, settings=S, noisy=n))(x0)
        for n in (True, False)
    ]
    assert runs[0].label == runs[1].label and int(runs[0].n_samples) == int(runs[1].n_samples) == 250
    np.testing.assert_allclose(np.asarray(runs[1].xs), np.asarray(runs[0].xs), rtol=1e-9, atol=1e-12)
    noisy = imp._replace(noise_std=(1e-3,) * 12)
    flown = simulate_implemented(x0, P, 0.5, implementation=noisy, settings=S)
    assert not np.allclose(np.asarray(flown.xs), np.asarray(runs[1].xs), rtol=1e-6, atol=1e-9)


def test_vmapped_per_sample_implementations_equal_single_runs():
    """Per-sample implementations (rate, delay, thrust-to-weight, mass, wind, noise, seed) in one vmap give
    the single runs' answers. Catches: a leaf broadcast across the batch instead of taken per sample, a
    per-sample rate that does not set its own period, keys shared between samples."""
    imps = [
        Implementation(control_rate_hz=500, thrust_to_weight=3.0, wind=(1.0, 0, 0)),
        Implementation(control_rate_hz=250, thrust_to_weight=0.5, wind=(40.0, 0, 0), delay_periods=1),
        Implementation(control_rate_hz=400, thrust_to_weight=2.0, m_factor=1.1, noise_std=(1e-3,) * 12, seed=5),
    ]
    x0s = np.stack([HOVER, HOVER, HOVER + np.r_[np.zeros(3), 0.01, -0.01, 0.0, np.zeros(6)]])
    t1 = 0.3
    singles = [simulate_implemented(x, P, t1, implementation=i, settings=S) for x, i in zip(x0s, imps, strict=True)]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *imps)
    every = max(sampled.grid(t1, float(i.control_rate_hz), S.n_save) for i in imps)
    core = jax.jit(jax.vmap(lambda x, im: sampled.simulate_implemented_batchable(x, P, t1, im, every, settings=S)))
    out = core(jnp.asarray(x0s), batch)
    assert list(out.label) == [s.label for s in singles] == ["not_converged", "violated", "converged"]
    for i, s in enumerate(singles):
        np.testing.assert_allclose(np.asarray(out.x_end[i]), np.asarray(s.x_end), rtol=1e-12, atol=1e-15)
        assert float(out.t_end[i]) == float(s.t_end) and int(out.n_samples[i]) == int(s.n_samples)
        assert int(out.violation_constraint[i]) == int(s.violation_constraint)
        np.testing.assert_allclose(float(out.saturation_fraction[i]), float(s.saturation_fraction))
