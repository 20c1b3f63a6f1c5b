"""Parameter/state validation: every error names the offending field."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lbcs_jax as lb


def test_scenarios_match_tables(sc1, sc2):
    p1, p2 = sc1.params, sc2.params
    np.testing.assert_array_equal(np.asarray(sc1.x0), [0, 0, 0, 0, 0, 0, 0.5, 0.5, 0.5, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(p1.gains.delta), [0.01, 0.05, 1000, 2, 1, 5])
    np.testing.assert_array_equal(np.asarray(p1.gains.gamma), [0.5, 0.5, 1e-6, 50, 50, 50])
    np.testing.assert_array_equal(np.asarray(p1.physical.kappa), [0.01] * 3 + [0.012] * 3)
    assert float(p1.gains.eps) == 1e-12 and float(p1.physical.Iz) == 4.856e-2
    np.testing.assert_array_equal(np.asarray(p2.target.tau), [50, 90, 85])
    np.testing.assert_array_equal(np.asarray(p2.gains.xi), [100] * 3)
    np.testing.assert_array_equal(np.asarray(p2.gains.delta), [0.1, 0.2, 0.05, 2, 1, 0.5])
    np.testing.assert_array_equal(np.asarray(p2.gains.gamma), [1, 2, 0.5, 100, 100, 100])
    np.testing.assert_array_equal(np.asarray(p2.physical.kappa), [0.01] * 6)
    # Table 2 overrides only what it lists.
    assert float(p2.physical.m) == 2.0 and float(p2.gains.eps) == 1e-12
    np.testing.assert_array_equal(np.asarray(sc2.x0), np.asarray(sc1.x0))
    assert sc1.t1 == sc2.t1 == 300.0
    for leaf in jax.tree_util.tree_leaves(p1):
        assert leaf.dtype == jnp.float64


@pytest.mark.parametrize(
    "kw, pattern",
    [
        (dict(m=0.0), r"physical\.m must be > 0"),
        (dict(Iz=-1.0), r"physical\.Iz must be > 0"),
        (dict(kappa=(0.01, 0.01, -0.1, 0, 0, 0)), r"physical\.kappa\[2\] \(κ3\) must be >= 0"),
        (dict(delta=(1, 1, 1, 1, 0, 1)), r"gains\.delta\[4\] \(δ5\) must be > 0"),
        (dict(xi=(1, -2, 1)), r"gains\.xi\[1\] \(ξ2\) must be > 0"),
        (dict(gamma=(1, 1, 1, 1, 1, -1)), r"gains\.gamma\[5\] \(γ6\) must be > 0"),
        (dict(eps=0.0), r"gains\.eps must be > 0"),
        (dict(vel_max=(1, 1, 0, 1, 1, 1)), r"limits\.vel_max\[2\] \(umax\) must be > 0"),
        (dict(angle_max=(np.pi / 2, 0.5, 0.5)), r"φmax\) must be < π/2"),
        (dict(angle_max=(0.5, 1.6, 0.5)), r"θmax\) must be < π/2"),
        (dict(angle_max=(0.5, 0.5, np.pi)), r"ψmax\) must be < π"),
        (dict(angle_max=(0.5, 0.5)), r"limits\.angle_max must have trailing shape \(3,\)"),
        (dict(delta=(1, 1, 1)), r"gains\.delta must have trailing shape \(6,\)"),
        (dict(tau=(0, np.nan, 85)), r"target\.tau\[1\] \(τ2\) must be finite"),
        (dict(l=np.inf), r"physical\.l must be finite"),
        (dict(radius=-1.0), r"target\.radius must be > 0"),
    ],
)
def test_validation_names_the_field(kw, pattern):
    with pytest.raises(ValueError, match=pattern):
        lb.make_params(**kw)


def test_batched_params_validate_per_leaf(sc1):
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), sc1.params)
    lb.params.validate_params(batch)
    bad = batch._replace(gains=batch.gains._replace(delta=batch.gains.delta.at[1, 3].set(-1.0)))
    with pytest.raises(ValueError, match=r"gains\.delta\[1, 3\] \(δ4\)"):
        lb.params.validate_params(bad)
    mixed = batch._replace(gains=batch.gains._replace(eps=jnp.ones(3)))
    with pytest.raises(ValueError, match="batch shape"):
        lb.params.validate_params(mixed)


def test_unknown_scenario_and_wrong_type():
    with pytest.raises(ValueError, match="scenario must be 1 or 2"):
        lb.scenario(3)
    with pytest.raises(TypeError, match="Params"):
        lb.params.validate_params({"m": 1})


@pytest.mark.parametrize(
    "index, value, pattern",
    [
        (8, 1.0, r"\|u\| = 1.0 >= umax"),
        (6, -1.5, r"\|v\| = 1.5 >= vmax"),
        (11, 1.0, r"\|r\| = 1.0 >= rmax"),
        (3, 0.8, r"\|phi\| = 0.8 >= φmax"),
        (5, -2.0, r"\|psi\| = 2.0 >= ψmax"),
        (0, np.nan, r"x0\[0\] \(x\) must be finite"),
    ],
)
def test_initial_state_outside_domain_is_refused(sc1, index, value, pattern):
    x0 = np.asarray(sc1.x0).copy()
    x0[index] = value
    with pytest.raises(ValueError, match=pattern):
        lb.params.validate_state(x0, sc1.params)
    with pytest.raises(ValueError, match=pattern):
        lb.simulate(x0, sc1.params, 1.0, settings=lb.Settings())


def test_wrong_state_shape(sc1):
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 12\)"):
        lb.params.validate_state(np.zeros(11), sc1.params)


def test_float32_is_refused(sc1):
    x32 = np.asarray(sc1.x0, dtype=np.float32)
    with pytest.raises(TypeError, match="float64"):
        lb.simulate(x32, sc1.params, 1.0, settings=lb.Settings())
    with pytest.raises(TypeError, match="float64"):
        lb.make_params(delta=np.ones(6, np.float32))


def test_disabling_x64_fails_loudly(sc1):
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(RuntimeError, match="jax_enable_x64"):
            lb.simulate(sc1.x0, sc1.params, 1.0, settings=lb.Settings())
    finally:
        jax.config.update("jax_enable_x64", True)


# ---- issue 37: every Table 1 value against the paper, and the API's batch and dtype checks ---------

# Table 1 of the paper (docs/paper-notes.md reads its κ entry: κ1..κ3 = 0.01, κ4..κ6 = 0.012), written out
# here independently of params.py: each field of the default Params and state, one by one.
TABLE_1 = {
    "physical.m": 2.0,
    "physical.l": 0.2,
    "physical.g": 9.8,
    "physical.Ix": 4.856e-3,
    "physical.Iy": 4.856e-3,
    "physical.Iz": 4.856e-2,
    "physical.kappa": [0.01, 0.01, 0.01, 0.012, 0.012, 0.012],
    "limits.vel_max": [1.0] * 6,
    "target.tau": [0.0, 0.0, 85.0],
    "gains.xi": [50.0, 50.0, 50.0],
    "gains.gamma": [0.5, 0.5, 1e-6, 50.0, 50.0, 50.0],
    "gains.delta": [0.01, 0.05, 1000.0, 2.0, 1.0, 5.0],
    "gains.eps": 1e-12,
}


@pytest.mark.parametrize("field", list(TABLE_1))
def test_every_table_1_value_is_the_papers(field, sc1):
    group, name = field.split(".")
    for p in (sc1.params, lb.make_params()):
        got = np.asarray(getattr(getattr(p, group), name))
        np.testing.assert_array_equal(got, np.asarray(TABLE_1[field]), err_msg=field)


def test_table_1_lists_every_field_the_paper_gives():
    # the fields the paper does not give (docs/paper-notes.md) are the only ones not pinned above
    not_in_paper = {"physical.k_F", "physical.k_M", "physical.thrust_max", "limits.angle_max", "target.radius"}
    groups = lb.Params.__annotations__
    fields = {f"{g}.{n}" for g, cls in groups.items() for n in cls._fields}
    assert fields - not_in_paper == set(TABLE_1)


def test_table_1_initial_state(sc1):
    # (x, y, z) = 0, φ = θ = ψ = 0, v = w = u = 0.5 m/s, q = p = r = 0 rad/s
    np.testing.assert_array_equal(np.asarray(sc1.x0), [0, 0, 0, 0, 0, 0, 0.5, 0.5, 0.5, 0, 0, 0])


def test_simulate_and_certify_refuse_a_batch_of_parameter_sets(sc1):
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a, a]), sc1.params)
    for call, name in (
        (lambda: lb.simulate(sc1.x0, batch, 1.0), "simulate"),
        (lambda: lb.certify(sc1.x0, batch), "certify"),
    ):
        with pytest.raises(ValueError, match=rf"^{name} takes one parameter set, got a batch of shape \(3,\)") as e:
            call()
        assert "lbcs_jax.sweep" in str(e.value) and "simulate_batchable" in str(e.value)
        assert "\n" not in str(e.value)


def test_a_complex_state_is_refused_not_cast(sc1):
    x0 = np.asarray(sc1.x0).astype(complex)
    x0[0] += 1e-3j
    with pytest.raises(TypeError, match="x0 has dtype complex128; states are real numbers"):
        lb.simulate(x0, sc1.params, 1.0)
    with pytest.raises(TypeError, match="complex128"):
        lb.certify(x0, sc1.params)
    with pytest.raises(TypeError, match="x0s has dtype complex128"):
        lb.sweep(np.stack([x0, x0]), sc1.params, 1.0, progress=False)
    with pytest.raises(TypeError, match="complex"):
        lb.params.validate_state(list(x0), sc1.params)
