"""Persistent lanes for the crossing solver (lbcs_jax.crossing_lanes): every row is what the sample
gives alone, through refills, the narrowing at the tail, max_steps and padding."""

from pathlib import Path

import jax
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax import crossing_lanes
from lbcs_jax.sweep_config import build_inputs, read_toml, validate_config

CONFIG = Path(__file__).resolve().parents[1] / "studies" / "configs" / "roa_table1.toml"


@pytest.fixture(scope="module")
def roa_starts():
    """Seven samples of the Table 1 ROA config (lateral offsets up to 2 m): their step counts to 1 s
    differ up to 8× (measured 91–703 at rtol 1e-7), so lanes are refilled and narrowed mid-run."""
    cfg = validate_config(read_toml(CONFIG))
    _, _, _, x0s, pb = build_inputs(cfg)
    return x0s[:7], jax.tree_util.tree_map(lambda a: a[:7], pb), cfg["settings"]


def test_the_last_sample_runs_in_one_lane_from_four_lanes_up():
    assert crossing_lanes.widths(16) == (16, 1)
    assert crossing_lanes.widths(4) == (4, 1)
    assert crossing_lanes.widths(3) == (3,)
    assert crossing_lanes.widths(1) == (1,)


@pytest.mark.parametrize("max_steps", [100_000, 400])
def test_each_row_is_the_sample_solved_alone(roa_starts, max_steps):
    """Four lanes (then one) on seven samples: step counts, results and labels exactly those of
    ``simulate_batchable`` on each sample alone, states and end times to the rounding of vectorised
    code (measured ≤ 3e-13 m; a stop at max_steps near the arrival, 1e-11 s); with n_valid = 5 the
    last two rows are padding, labelled nonfinite, the others the same. The short cap stops some
    samples at max_steps, in lanes as alone (planted: a lane that restarts its sample when the run
    narrows, or a refill that takes the wrong sample, fails)."""
    x0s, pb, s = roa_starts
    s = s._replace(n_save=11, max_steps=max_steps)
    lanes = jax.jit(lambda x, p, nv: crossing_lanes.lane_solve(x, p, 1.0, s, lanes=4, n_valid=nv))
    one = jax.jit(lambda x0, p: lb.simulate_batchable(x0, p, 0.0, 1.0, s))
    got = lanes(x0s, pb, 7)
    alone = [one(x0s[k], jax.tree_util.tree_map(lambda a, k=k: a[k], pb)) for k in range(7)]
    want = jax.tree_util.tree_map(lambda *v: np.stack(v), *alone)
    steps = np.asarray(want.num_steps)
    assert steps.max() > 2 * steps.min()  # the lanes do get refilled and narrowed
    if max_steps < 1000:
        assert 0 < np.sum(np.asarray(want.label) == "max_steps") < 7
    assert got.num_steps.dtype == want.num_steps.dtype
    for name in ("num_steps", "solver_result", "label"):
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), err_msg=name)
    np.testing.assert_allclose(np.asarray(got.t_end), np.asarray(want.t_end), rtol=1e-9, atol=0)
    np.testing.assert_allclose(np.asarray(got.xs), np.asarray(want.xs), rtol=1e-9, atol=1e-11)

    padded = lanes(x0s, pb, 5)
    assert list(np.asarray(padded.label)[5:]) == ["nonfinite", "nonfinite"]
    assert np.all(np.isnan(np.asarray(padded.t_end)[5:]))
    np.testing.assert_array_equal(np.asarray(padded.num_steps)[:5], steps[:5])
    np.testing.assert_allclose(np.asarray(padded.xs)[:5], np.asarray(want.xs)[:5], rtol=1e-9, atol=1e-11)


def test_the_mirror_model_is_refused(roa_starts):
    x0s, pb, s = roa_starts
    with pytest.raises(ValueError, match="lateral='full'"):
        crossing_lanes.lane_solve(x0s, pb, 1.0, s._replace(lateral="mirror"), lanes=2)
