"""``lb.simulate``, the one entry point of one run (lbcs_jax.one_run): without ``implementation`` it is the
ideal loop's ``lbcs_jax.simulate.simulate``, with one it is ``simulate_implemented``, leaf for leaf."""

import jax
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.sampled import ImplementedRun, simulate_implemented
from lbcs_jax.simulate import simulate as simulate_ideal

SC = lb.scenario(1)
X0 = np.concatenate([np.asarray(SC.params.target.tau) + np.array([0.0, 0.0, 0.3]), np.zeros(9)])


def same(a, b) -> bool:
    la, lb_ = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb_) and all(
        np.array_equal(np.asarray(u), np.asarray(v), equal_nan=True) for u, v in zip(la, lb_, strict=False)
    )


@pytest.mark.parametrize(
    "imp", [lb.Implementation(control_rate_hz=500.0), lb.Implementation(control_rate_hz=200.0, thrust_to_weight=2.0)]
)
def test_with_an_implementation_it_is_simulate_implemented(imp):
    """Catches the entry point flying another implementation, dropping the settings or the integration
    between samples, or returning the ideal loop's trajectory."""
    s = lb.Settings(n_save=51)
    got = lb.simulate(X0, SC.params, 0.5, implementation=imp, settings=s, substeps=2)
    assert isinstance(got, ImplementedRun)
    assert same(got, simulate_implemented(X0, SC.params, 0.5, implementation=imp, settings=s, substeps=2))
    assert not same(got, simulate_implemented(X0, SC.params, 0.5, implementation=imp, settings=s))


def test_without_one_it_is_the_ideal_loop_with_every_option_passed():
    """Catches options of the ideal loop (t0, settings, setting overrides) lost on the way, or the ideal
    ``Implementation()`` not handed to the ideal loop."""
    s = lb.Settings(solver="tsit5", n_save=41)
    got = lb.simulate(X0, SC.params, 2.0, t0=0.5, settings=s, rtol=1e-7)
    assert isinstance(got, lb.Trajectory) and same(
        got, simulate_ideal(X0, SC.params, 2.0, t0=0.5, settings=s, rtol=1e-7)
    )
    assert not same(got, simulate_ideal(X0, SC.params, 2.0, settings=s, rtol=1e-7))
    ideal = lb.simulate(X0, SC.params, 2.0, implementation=lb.Implementation(), settings=s)
    assert isinstance(ideal, ImplementedRun) and ideal.label == simulate_ideal(X0, SC.params, 2.0, settings=s).label


def test_options_of_the_other_loop_are_refused_in_one_line():
    imp = lb.Implementation(control_rate_hz=500.0)
    for kw, msg in [
        (dict(implementation=imp, verify=True), "settings only, not verify"),
        (dict(implementation=imp, t0=1.0, rtol=1e-9), "not rtol, t0"),
        (dict(method="rk4"), "implemented loop's"),
    ]:
        with pytest.raises(ValueError, match=msg) as e:
            lb.simulate(X0, SC.params, 1.0, **kw)
        assert "\n" not in str(e.value)
