"""Persistent lanes (lbcs_jax.lanes): the same labels and values as vmapped diffeqsolve runs,
whatever the number of lanes, and idle lanes that cannot perturb the working ones."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.lanes import lane_solve, unrolled_erk_step
from lbcs_jax.simulate import SOLVERS, STIFF_STEP_CONTROL, vector_field
from lbcs_jax.sweep import _take, broadcast_params, place, set_param_column, sweep

_vmapped = jax.jit(jax.vmap(lb.simulate_batchable, (0, 0, None, None, None)), static_argnums=4)
_lanes = jax.jit(lane_solve, static_argnames=("settings", "lanes", "unrolled"))


def mixed_batch(p, x0_far):
    """Five samples that end in different ways (measured with Tsit5 over 20 s)."""
    bad = p._replace(gains=p.gains._replace(delta=p.gains.delta.at[0].set(-0.1)))  # anti-damped x channel
    easy = np.zeros(12)
    easy[:3] = np.asarray(p.target.tau) - np.array([0.0, 0.0, 0.5])
    higher = easy.copy()
    higher[2] += 0.8
    anti = easy.copy()
    anti[6] = 0.2
    x0s = np.stack([easy, np.asarray(x0_far), anti, higher, np.asarray(x0_far)])
    pb = jax.tree_util.tree_map(lambda *a: jnp.stack(a), p, p, bad, p, p)
    return jnp.asarray(x0s), pb


@pytest.mark.parametrize(
    "settings, expected",
    [
        # 7599 and 7363 steps for the two easy starts: a cap between them splits them.
        (
            lb.Settings(solver="tsit5", rtol=1e-10, atol=1e-12, n_save=41, max_steps=7480),
            ["max_steps", "not_converged", "lyapunov_increase", "converged", "not_converged"],
        ),
        # The paper's coordinates at rtol 1e-3 step the far start out of D(L) within 2 ms.
        (
            lb.Settings(solver="tsit5", n_save=41, formulation="natural", rtol=1e-3, atol=1e-6),
            ["converged", "left_domain", "lyapunov_increase", "converged", "left_domain"],
        ),
    ],
)
def test_lanes_give_the_labels_and_values_of_vmapped_simulate(sc1, settings, expected):
    x0s, pb = mixed_batch(sc1.params, sc1.x0)
    ref = _vmapped(x0s, pb, 0.0, 20.0, settings)
    assert list(ref.label) == expected  # the batch really mixes outcomes
    for lanes in (1, 2, 5):
        tr = _lanes(x0s, pb, 20.0, settings=settings, lanes=lanes)
        assert list(tr.label) == expected, lanes
        np.testing.assert_array_equal(np.asarray(tr.solver_result), np.asarray(ref.solver_result))
        # Where the step cap stops a run, its end depends on the step sequence (below).
        capped = np.asarray(ref.outcome) == lb.OUTCOMES.index("max_steps")
        for f in ("t_end", "event_time"):
            a, b = np.asarray(getattr(tr, f)), np.asarray(getattr(ref, f))
            np.testing.assert_allclose(a[~capped], b[~capped], rtol=1e-9, err_msg=f)
            np.testing.assert_allclose(a[capped], b[capped], rtol=0.02, err_msg=f)
        np.testing.assert_array_equal(np.asarray(tr.valid)[~capped], np.asarray(ref.valid)[~capped])
        # Rounding differs between the kernels, so the step sequences differ by a few steps.
        steps, ref_steps = np.asarray(tr.num_steps), np.asarray(ref.num_steps)
        assert np.all(np.abs(steps - ref_steps) <= 0.02 * ref_steps + 2), (steps, ref_steps)
        v = np.asarray(ref.valid) & np.asarray(tr.valid)
        np.testing.assert_allclose(np.asarray(tr.xs)[v], np.asarray(ref.xs)[v], rtol=1e-6, atol=1e-6)


def test_padding_rows_are_not_integrated_and_say_so(sc1):
    s = lb.Settings(solver="tsit5", n_save=11)
    x0s = jnp.asarray(place(np.zeros(12), ["z"], [[-0.5], [0.3], [0.1]], sc1.params))
    tr = _lanes(x0s, broadcast_params(sc1.params, 3), 5.0, settings=s, lanes=2, n_valid=2)
    assert list(tr.label[:2]) == [lb.simulate(x0, sc1.params, 5.0, settings=s).label for x0 in x0s[:2]]
    assert tr.label[2] == "nonfinite"
    assert int(tr.num_steps[2]) == 0 and np.isnan(float(tr.t_end[2]))


def test_idle_lanes_do_not_perturb_the_working_ones(sc1):
    # Kvaerno5 decides some branches over all lanes at once (the FSAL first stage): an idle lane
    # left at its first step used to move the others' final states by ~1e-14 m. Now bitwise.
    s = lb.Settings(solver="kvaerno5", rtol=1e-10, atol=1e-12, n_save=11, max_steps=20_000)
    x0s = jnp.asarray(place(np.zeros(12), ["z"], [[-0.5], [-0.5], [-0.4], [-0.4]], sc1.params))
    pb = set_param_column(broadcast_params(sc1.params, 4), "gains.delta[2]", [1000.0, 500.0, 1000.0, 500.0])
    full = _lanes(x0s, pb, 10.0, settings=s, lanes=4)
    idx = np.array([0, 2, 2, 2])
    part = _lanes(x0s[idx], _take(pb, idx), 10.0, settings=s, lanes=4, n_valid=2)
    np.testing.assert_array_equal(np.asarray(part.x_end)[:2], np.asarray(full.x_end)[[0, 2]])
    np.testing.assert_array_equal(np.asarray(part.num_steps)[:2], np.asarray(full.num_steps)[[0, 2]])


def test_sweep_rows_with_and_without_lanes_agree(sc1):
    s = lb.Settings(solver="tsit5", n_save=41, max_steps=20_000)
    x0s = place(np.zeros(12), ["z"], np.linspace(-0.9, 0.9, 7)[:, None], sc1.params)
    a = sweep(x0s, sc1.params, 20.0, settings=s, chunk_size=4, lanes=2, progress=False)  # last chunk padded
    b = sweep(x0s, sc1.params, 20.0, settings=s, chunk_size=4, lanes=None, progress=False)
    np.testing.assert_array_equal(a.outcome, b.outcome)
    np.testing.assert_allclose(a.final_distance, b.final_distance, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(a.min_D, b.min_D, rtol=1e-6)
    np.testing.assert_allclose(a.L0, b.L0, rtol=1e-12)
    np.testing.assert_array_equal(np.isnan(a.reach_time), np.isnan(b.reach_time))
    with pytest.raises(ValueError, match="lanes"):
        sweep(x0s, sc1.params, 20.0, settings=s, lanes=0, progress=False)


def test_one_lane_gives_diffeqsolve_step_counts_and_end_exactly(sc1):
    # Same kernel width (one), same step (diffrax's, unrolled=False), same book-keeping: the same
    # accepted and rejected steps and the same end state, bitwise (Tsit5, against a vmapped batch of one).
    s = lb.Settings(solver="tsit5", n_save=41, max_steps=7480)
    x0s, pb = mixed_batch(sc1.params, sc1.x0)
    for i in range(5):
        ref = _vmapped(x0s[i : i + 1], _take(pb, np.array([i])), 0.0, 20.0, s)
        tr = _lanes(x0s[i : i + 1], _take(pb, np.array([i])), 20.0, settings=s, lanes=1, unrolled=False)
        for f in ("outcome", "num_steps", "num_accepted", "num_rejected", "t_end", "x_end", "solver_result"):
            np.testing.assert_array_equal(np.asarray(getattr(tr, f)), np.asarray(getattr(ref, f)), err_msg=f)


def test_lanes_that_finish_together_each_take_a_new_sample(sc1):
    # Duplicated samples finish in the same iteration, so one refill hands out several samples.
    s = lb.Settings(solver="tsit5", n_save=11)
    z = np.array([-0.5, -0.5, 0.3, 0.3, 0.1, 0.1, -0.2])
    x0s = jnp.asarray(place(np.zeros(12), ["z"], z[:, None], sc1.params))
    pb = broadcast_params(sc1.params, len(z))
    tr = _lanes(x0s, pb, 5.0, settings=s, lanes=2)
    alone = _lanes(x0s, pb, 5.0, settings=s, lanes=len(z))
    xe = np.asarray(tr.x_end)
    assert np.all(np.asarray(tr.num_steps) > 0) and np.all(np.asarray(tr.t_end) == 5.0)
    for i in (0, 2, 4):
        np.testing.assert_array_equal(xe[i], xe[i + 1])
    np.testing.assert_allclose(xe, np.asarray(alone.x_end), rtol=1e-7, atol=1e-9)


def test_a_start_outside_the_domain_takes_no_step(sc1):
    # |u| above its bound: the barrier coordinate is NaN, the stop condition holds at t = 0.
    s = lb.Settings(solver="tsit5", n_save=11)
    x0 = place(np.zeros(12), ["z"], [[-0.5], [-0.4]], sc1.params)
    x0[0, 8] = 2.0 * float(sc1.params.limits.vel_max[2])
    x0s, pb = jnp.asarray(x0), broadcast_params(sc1.params, 2)
    ref = _vmapped(x0s, pb, 0.0, 5.0, s)
    tr = _lanes(x0s, pb, 5.0, settings=s, lanes=2, n_valid=7)  # n_valid > n is clipped to n
    assert tr.label[0] == ref.label[0] == "nonfinite"
    for f in ("num_steps", "t_end", "valid", "solver_result"):
        np.testing.assert_array_equal(np.asarray(getattr(tr, f))[0], np.asarray(getattr(ref, f))[0], err_msg=f)
    assert int(tr.num_steps[0]) == 0 and tr.label[1] == ref.label[1]
    with pytest.raises(ValueError, match="t1 must be > 0"):
        sweep(x0[1:], sc1.params, 0.0, settings=s, progress=False)


def test_verified_sweep_with_lanes_matches_simulate(sc1):
    # verify= runs the second integration with lanes too; the rows must say what simulate(verify=) says,
    # both where the two runs agree and where a far too strict verify_atol makes them part.
    partner = lb.Settings(solver="dopri5", n_save=21, rtol=1e-9, atol=1e-11)
    x0s = place(np.zeros(12), ["z"], [[-0.6], [-0.2], [0.4]], sc1.params)
    for verify_atol, parted in ((1e-6, False), (1e-13, True)):
        s = lb.Settings(solver="tsit5", n_save=21, rtol=1e-8, atol=1e-10, verify_atol=verify_atol, verify_rtol=0.0)
        a = sweep(x0s, sc1.params, 8.0, settings=s, verify=partner, chunk_size=3, lanes=2, progress=False)
        assert np.all(np.isfinite(a.parted_at) == parted)
        if parted:  # the vmapped chunk (lanes=None) too, where the comparison decides every label
            b = sweep(x0s, sc1.params, 8.0, settings=s, verify=partner, chunk_size=3, lanes=None, progress=False)
            np.testing.assert_array_equal(a.outcome, b.outcome)
            assert np.all(np.isfinite(b.parted_at))
        if parted:
            assert set(a.label) == {"unresolved"}
        else:
            assert set(a.label) <= {"converged", "not_converged"}
        for i, x0 in enumerate(x0s):
            tr = lb.simulate(x0, sc1.params, 8.0, settings=s, verify=partner)
            assert a.label[i] == tr.label
            assert np.isfinite(a.parted_at[i]) == np.isfinite(float(tr.parted_at))


@pytest.mark.parametrize("solver", ["tsit5", "dopri5", "dopri8"])
def test_unrolled_step_is_diffrax_step_up_to_rounding(sc1, solver):
    # The same step from diffrax's own stage loop: solution, error estimate, the dense increments
    # and the next FSAL stage, from a fresh start (diffrax evaluates f0 itself) at two step sizes.
    form = lb.formulation.FORMULATIONS["barrier"]
    args = (sc1.params, form)
    sol = SOLVERS[solver]()
    term = diffrax.ODETerm(vector_field)
    erk = unrolled_erk_step(sol.tableau, vector_field)
    step = jax.jit(lambda t1, y0, f0, p: erk(0.0, t1, y0, f0, (p, form)))
    ref_step = jax.jit(
        lambda t1, y0, p: sol.step(term, 0.0, t1, y0, (p, form), sol.init(term, 0.0, t1, y0, (p, form)), False)
    )
    x0s, _ = mixed_batch(sc1.params, sc1.x0)
    # Step sizes with error estimates from ~1e-14 to ~1e-3 (measured); longer ones leave D(L) (from
    # the far start sc1.x0, a 1 ms mode, already at 1e-4 s).
    for i, hs in ((0, (1e-4, 2e-3)), (1, (1e-6, 1e-5)), (2, (1e-4, 2e-3)), (3, (1e-4, 2e-3))):
        y0 = form.to_internal(x0s[i], sc1.params)
        for h in hs:
            y1, err, dense, (_, f1), _ = ref_step(h, y0, sc1.params)
            u1, uerr, uks, uf1 = step(h, y0, vector_field(0.0, y0, args), sc1.params)
            scale = float(jnp.max(jnp.abs(dense["k"])))
            assert np.all(np.isfinite(dense["k"])) and float(jnp.max(jnp.abs(err))) > 0  # an error to compare
            np.testing.assert_allclose(u1, y1, rtol=1e-14, atol=1e-14 * scale)
            np.testing.assert_allclose(uks, dense["k"], rtol=0, atol=1e-13 * scale)
            np.testing.assert_allclose(uerr, err, rtol=0, atol=1e-13 * scale)
            np.testing.assert_allclose(uf1 * h, f1 * h, rtol=0, atol=1e-12 * scale)
    with pytest.raises(ValueError, match="FSAL"):
        unrolled_erk_step(diffrax.Kvaerno5().tableau, vector_field)


def test_stage_boundaries_leave_the_step_bitwise_the_same(sc1):
    """A stage state behind its boundary (``zero`` given, as lane_solve does for Dopri8) is the same
    value: the step's solution, error, increments and next stage those without it up to rounding (XLA
    contracts the fused combination differently; in lane_solve on the benign benchmark starts the
    results were bitwise the same, docs/performance.md)."""
    form = lb.formulation.FORMULATIONS["barrier"]
    erk = unrolled_erk_step(SOLVERS["dopri8"]().tableau, vector_field)
    with_b = jax.jit(lambda h, y0, f0, p, z: erk(0.0, h, y0, f0, (p, form), z))
    without = jax.jit(lambda h, y0, f0, p: erk(0.0, h, y0, f0, (p, form)))
    x0s, _ = mixed_batch(sc1.params, sc1.x0)
    for x0, h in zip(x0s[:4], (1e-4, 1e-6, 1e-4, 1e-4), strict=True):  # steps inside D(L), as above
        y0 = form.to_internal(x0, sc1.params)
        f0 = vector_field(0.0, y0, (sc1.params, form))
        a = with_b(h, y0, f0, sc1.params, 0.0)
        b = without(h, y0, f0, sc1.params)
        assert np.all(np.isfinite(a[2]))
        for u, v in zip(a, b, strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-15, atol=1e-15 * float(np.max(np.abs(a[2]))))


@pytest.mark.parametrize("solver", ["tsit5", "dopri8"])
def test_unrolled_step_evaluates_at_diffrax_stage_times(solver):
    # The closed loop is autonomous, so only a time-dependent field checks the stage times.
    def vf(t, y, args):
        return jnp.cos(3.0 * t) * y + t**2

    sol, term = SOLVERS[solver](), diffrax.ODETerm(vf)
    y0, t0, t1 = jnp.array([1.0, -0.5]), 0.3, 0.55
    y1, err, dense, (_, f1), _ = sol.step(term, t0, t1, y0, None, sol.init(term, t0, t1, y0, None), False)
    u1, uerr, uks, uf1 = unrolled_erk_step(sol.tableau, vf)(t0, t1, y0, vf(t0, y0, None), None)
    assert float(jnp.max(jnp.abs(err))) > 1e-12  # a step long enough for the times to matter
    for u, d in ((u1, y1), (uerr, err), (uks, dense["k"]), (uf1, f1)):
        np.testing.assert_allclose(u, d, rtol=1e-13, atol=1e-15)


def test_one_lane_implicit_gives_diffeqsolve_step_counts_and_end_exactly(sc1):
    # Kvaerno5 always steps with diffrax's solver.step: with one lane, bitwise as diffeqsolve.
    s = lb.Settings(solver="kvaerno5", rtol=1e-8, atol=1e-10, n_save=11, **STIFF_STEP_CONTROL)
    x0s, pb = mixed_batch(sc1.params, sc1.x0)
    for i in (1, 2):  # the far start (Table 1's 1 ms mode) and the anti-damped one
        ref = _vmapped(x0s[i : i + 1], _take(pb, np.array([i])), 0.0, 10.0, s)
        tr = _lanes(x0s[i : i + 1], _take(pb, np.array([i])), 10.0, settings=s, lanes=1)
        assert int(ref.num_rejected[0]) > 0  # the comparison covers rejected steps
        for f in ("outcome", "num_steps", "num_accepted", "num_rejected", "t_end", "x_end", "solver_result"):
            np.testing.assert_array_equal(np.asarray(getattr(tr, f)), np.asarray(getattr(ref, f)), err_msg=f)
