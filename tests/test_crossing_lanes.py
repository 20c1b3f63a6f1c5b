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
    """Seven samples of the Table 1 ROA config (lateral offsets up to 2 m), whose step counts to 1 s
    differ up to 8× (measured 91–703 at rtol 1e-7), so lanes are refilled and narrowed mid-run, and an
    eighth start with a NaN entry, which stops with code 2 (281 steps, measured)."""
    cfg = validate_config(read_toml(CONFIG))
    _, _, _, x0s, pb = build_inputs(cfg)
    x0s = np.asarray(x0s)[:8].copy()
    x0s[7, 7] = np.nan
    return x0s, jax.tree_util.tree_map(lambda a: a[:8], pb), cfg["settings"]


def test_the_last_sample_runs_in_one_lane_from_four_lanes_up():
    assert crossing_lanes.widths(16) == (16, 1)
    assert crossing_lanes.widths(4) == (4, 1)
    assert crossing_lanes.widths(3) == (3,)
    assert crossing_lanes.widths(1) == (1,)


def _assert_rows_equal(got, want, rows):
    """Every Trajectory field on ``rows``: integers, booleans and labels exactly, floats to the
    rounding of vectorised code (measured ≤ 3e-13 m; a stop at max_steps near the arrival, 1e-11 s)."""
    for name in want._fields:
        a, b = np.asarray(getattr(got, name))[rows], np.asarray(getattr(want, name))[rows]
        assert a.dtype == b.dtype, name
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("max_steps, lanes", [(100_000, 4), (400, 4), (100_000, 2), (100_000, 16)])
def test_each_row_is_the_sample_solved_alone(roa_starts, max_steps, lanes):
    """Eight samples in 4 lanes (then one), in 2 (one width) and in more lanes than samples: every
    field of every row is what ``simulate_batchable`` gives on that sample alone (step counts,
    results and labels exactly; the NaN start's code 2 too). With n_valid = 5 the last three rows are
    padding, labelled nonfinite, the others the same. The short cap stops some samples at max_steps,
    in lanes as alone (planted: a lane that restarts its sample when the run narrows, a refill that
    takes the wrong sample, an end state from the wrong saved time, code 2 written as 1: each fails)."""
    x0s, pb, s = roa_starts
    s = s._replace(n_save=11, max_steps=max_steps)
    run = jax.jit(lambda x, p, nv: crossing_lanes.lane_solve(x, p, 1.0, s, lanes=lanes, n_valid=nv))
    one = jax.jit(lambda x0, p: lb.simulate_batchable(x0, p, 0.0, 1.0, s))
    alone = [one(x0s[k], jax.tree_util.tree_map(lambda a, k=k: a[k], pb)) for k in range(8)]
    want = jax.tree_util.tree_map(lambda *v: np.stack(v), *alone)
    steps = np.asarray(want.num_steps)
    assert steps[:7].max() > 2 * steps[:7].min()  # the lanes do get refilled and narrowed
    assert want.label[7] == "nonfinite" and int(want.solver_result[7]) != int(want.solver_result[0])
    if max_steps < 1000:
        assert 0 < np.sum(np.asarray(want.label) == "max_steps") < 7
    _assert_rows_equal(run(x0s, pb, 8), want, slice(None))

    padded = run(x0s, pb, 5)
    assert list(np.asarray(padded.label)[5:]) == ["nonfinite"] * 3
    assert np.all(np.isnan(np.asarray(padded.t_end)[5:])) and np.all(np.asarray(padded.num_steps)[5:] == 0)
    _assert_rows_equal(padded, want, slice(0, 5))


def _assert_bitwise(got, want):
    for name in want._fields:
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), err_msg=name)


@pytest.mark.parametrize("lanes, n_valid", [(4, 8), (2, 8)])
def test_the_widest_phase_then_the_rest_give_every_width_bitwise(roa_starts, lanes, n_valid):
    """``lane_solve_widest`` stops where one lane would take over and says the run is pending;
    ``lane_solve_rest`` from its carry gives what ``lane_solve`` gives, bit for bit (with padding: the
    sweep test below). With
    two lanes there is one width: the widest phase is the whole run, not pending (planted: a rest phase
    that started its lanes again, or lost the rows written before the narrowing, would differ)."""
    x0s, pb, s = roa_starts
    s = s._replace(n_save=11)
    kw = dict(lanes=lanes)
    whole = jax.jit(lambda x, p, nv: crossing_lanes.lane_solve(x, p, 1.0, s, n_valid=nv, **kw))(x0s, pb, n_valid)
    widest = jax.jit(lambda x, p, nv: crossing_lanes.lane_solve_widest(x, p, 1.0, s, n_valid=nv, **kw))
    labelled = jax.jit(lambda p, c: crossing_lanes.lane_trajectories(p, 1.0, s, c))
    carry = widest(x0s, pb, n_valid)
    first = labelled(pb, carry)
    going = bool(crossing_lanes.pending(carry, n_valid))
    assert going == (len(crossing_lanes.widths(lanes)) > 1)  # these starts' step counts differ up to 8x
    if not going:
        _assert_bitwise(first, whole)
        return
    assert np.sum(np.isnan(np.asarray(first.t_end)[:n_valid])) == 1  # the straggler's row is not written yet
    rest = jax.jit(lambda x, p, c, nv: crossing_lanes.lane_solve_rest(x, p, 1.0, s, carry=c, n_valid=nv, **kw))
    _assert_bitwise(labelled(pb, rest(x0s, pb, carry, n_valid)), whole)


def test_a_sweep_compiles_the_one_lane_width_only_for_a_straggler(roa_starts, monkeypatch):
    """``sweep`` runs a chunk's crossing lanes at their widest width and compiles the narrower one only
    when a sample is left running: not when every lane stops at the step cap together (the widest
    phase's rows are then the rows), and with a straggler and a padded chunk its rows are bitwise
    those of one ``sweep_rows`` call (planted: a chunk that kept the widest phase's rows of a pending
    sample would differ; a sweep that always compiled the rest would be seen). With a verification
    partner (two carries) the same held at cd47858 (this test then; dropped for ≈ 40 s of compiling)."""
    import importlib

    sw = importlib.import_module("lbcs_jax.sweep")
    x0s, pb, s = roa_starts
    x0s, pb, s = x0s[:7], jax.tree_util.tree_map(lambda a: a[:7], pb), s._replace(n_save=11)
    lowered, real = [], sw._sweep_rows_rest_jit

    class Spy:
        def lower(self, *args, **kw):
            lowered.append(kw["lanes"])
            return real.lower(*args, **kw)

    monkeypatch.setattr(sw, "_sweep_rows_rest_jit", Spy())
    pad = lambda a: np.concatenate([a, a[-1:]])  # noqa: E731  the sweep pads a chunk with its last sample

    def assert_one_call(got, k, size, settings, verify):
        """Rows 0..k-1 of the sweep are those of one sweep_rows call on a chunk of ``size``."""
        xs, ps = x0s[:k], jax.tree_util.tree_map(lambda a: a[:k], pb)
        while len(xs) < size:
            xs, ps = pad(xs), jax.tree_util.tree_map(pad, ps)
        want = sw._sweep_rows_jit(xs, ps, 1.0, settings=settings, verify=verify, lanes=4, n_valid=k)
        for name in want._fields:
            np.testing.assert_array_equal(getattr(got, name)[:k], np.asarray(getattr(want, name))[:k], err_msg=name)

    kw = dict(lanes=4, workers=1, progress=False)
    capped_s = s._replace(max_steps=50)
    capped = sw.sweep(x0s, pb, 1.0, settings=capped_s, chunk_size=4, **kw)
    assert list(capped.label) == ["max_steps"] * 7 and lowered == []
    assert_one_call(capped, 4, 4, capped_s, None)  # the first chunk: the widest phase's rows
    got = sw.sweep(x0s, pb, 1.0, settings=s, chunk_size=8, **kw)
    assert lowered == [4]  # one chunk, one straggler: the rest compiled once
    assert_one_call(got, 7, 8, s, None)


def test_a_carry_of_other_samples_is_refused(roa_starts):
    x0s, pb, s = roa_starts
    widest = jax.jit(lambda x, p: crossing_lanes.lane_solve_widest(x, p, 0.1, s._replace(n_save=3), lanes=4))
    carry = widest(x0s, pb)
    small = jax.tree_util.tree_map(lambda a: a[:6], pb)
    with pytest.raises(ValueError, match="a carry of 8 samples in 4 lanes does not belong to 6 samples in 4 lanes"):
        crossing_lanes.lane_solve_rest(x0s[:6], small, 0.1, s._replace(n_save=3), carry=carry, lanes=4)


def test_solve_lanes_refuses_an_empty_run(roa_starts):
    from lbcs_jax import crossing
    from lbcs_jax.formulation import FORMULATIONS

    x0s, pb, s = roa_starts
    with pytest.raises(ValueError, match="needs samples"):
        crossing_lanes.solve_lanes(
            x0s[:0],
            pb,
            FORMULATIONS["barrier"],
            np.linspace(0, 1, 3),
            rtol=1e-7,
            atol=1e-9,
            max_steps=10,
            tableau=crossing.DP5,
        )


def test_the_mirror_model_is_refused(roa_starts):
    x0s, pb, s = roa_starts
    with pytest.raises(ValueError, match="lateral='full'"):
        crossing_lanes.lane_solve(x0s, pb, 1.0, s._replace(lateral="mirror"), lanes=2)
