"""Sweeps: batched rows equal single runs, per-sample params, devices, resume, statistics, configs."""

import csv
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.sweep import (
    broadcast_params,
    place,
    roa_summary,
    sample_box,
    set_param_column,
    sweep,
    wilson_interval,
)
from lbcs_jax.sweep_config import load_config, run_config, validate_config

S = lb.Settings(n_save=61, max_steps=20_000)
T1 = 30.0


def vertical_starts(params, offsets):
    base = np.zeros(12)
    return place(base, ["z"], np.asarray(offsets)[:, None], params)


def test_sweep_rows_equal_simulate_one_by_one(sc1):
    x0s = vertical_starts(sc1.params, [-0.6, -0.3, 0.4, 0.0])
    res = sweep(x0s, sc1.params, T1, settings=S, chunk_size=4, progress=False)
    for i, x0 in enumerate(x0s):
        tr = lb.simulate(x0, sc1.params, T1, settings=S)
        assert res.label[i] == tr.label
        # Batched kernels round differently, so the adaptive step sequence differs slightly
        # (measured: 4899 vs 4907 steps); values agree at the solver's tolerance (1e-10).
        assert abs(int(res.num_steps[i]) - int(tr.num_steps)) <= 0.02 * int(tr.num_steps)
        assert float(res.final_distance[i]) == pytest.approx(float(tr.final_distance), rel=1e-8, abs=1e-12)
        L = np.asarray(tr.L)[np.asarray(tr.valid)]
        assert float(res.L0[i]) == pytest.approx(L[0], rel=1e-12)
        assert float(res.LT[i]) == pytest.approx(L[-1], rel=1e-6, abs=1e-12)
        reach = np.asarray(tr.ts)[np.argmax(np.linalg.norm(np.asarray(tr.ys)[:, :3], axis=1) <= 1.0)]
        assert float(res.reach_time[i]) == pytest.approx(reach)
        assert float(res.max_vel_frac[i, 2]) == pytest.approx(np.max(np.abs(np.asarray(tr.xs)[:, 8])), rel=1e-8)
    assert list(res.label) == ["converged"] * 4


def test_per_sample_params_equal_separate_batches(sc1):
    x0s = vertical_starts(sc1.params, [-0.5, -0.5, -0.4, -0.4])
    pb = broadcast_params(sc1.params, 4)
    pb = set_param_column(pb, "gains.delta[2]", [1000.0, 500.0, 1000.0, 500.0])
    mixed = sweep(x0s, pb, T1, settings=S, chunk_size=4, progress=False)
    for d3, rows in ((1000.0, [0, 2]), (500.0, [1, 3])):
        p = lb.scenario(1, delta=(0.01, 0.05, d3, 2.0, 1.0, 5.0)).params
        sep = sweep(x0s[rows], p, T1, settings=S, chunk_size=4, progress=False)
        np.testing.assert_array_equal(mixed.outcome[rows], sep.outcome)
        np.testing.assert_allclose(mixed.final_distance[rows], sep.final_distance, rtol=1e-12, atol=1e-15)
    assert mixed.num_steps[0] != mixed.num_steps[1]  # the gains really differ per sample


def test_interrupt_and_resume_is_bit_identical(sc1, tmp_path):
    x0s = vertical_starts(sc1.params, np.linspace(-0.8, 0.8, 6))
    full = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=tmp_path / "a")
    part = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=tmp_path / "b", max_chunks=1)
    assert len(part.outcome) == 2
    assert len(list((tmp_path / "b" / "chunks").glob("chunk_*.npz"))) == 1
    resumed = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=tmp_path / "b")
    for f in full._fields:
        np.testing.assert_array_equal(getattr(full, f), getattr(resumed, f), err_msg=f)
    with pytest.raises(ValueError, match="different sweep"):
        sweep(x0s[:4], sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=tmp_path / "b")


def test_workers_do_not_change_the_rows(sc1):
    x0s = vertical_starts(sc1.params, np.linspace(-0.8, 0.8, 5))
    one = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, workers=1)
    three = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, workers=3)
    for f in one._fields:
        np.testing.assert_array_equal(getattr(one, f), getattr(three, f), err_msg=f)
    with pytest.raises(ValueError, match="workers"):
        sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, workers=0)


def test_threaded_interrupt_and_resume_cover_a_contiguous_prefix(sc1, tmp_path):
    x0s = vertical_starts(sc1.params, np.linspace(-0.8, 0.8, 8))
    full = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, workers=1)
    d = tmp_path / "t"
    part = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=d, max_chunks=2, workers=2)
    assert len(part.outcome) == 4  # chunks 0 and 1, the second one computed in the pool
    (d / "chunks" / "chunk_00000.npz").unlink()  # as if an interrupted threaded run finished chunk 1 only
    again = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=d, max_chunks=1, workers=2)
    assert len(again.outcome) == 4  # recomputed chunk 0, loaded chunk 1, stopped before chunk 2
    np.testing.assert_array_equal(again.outcome, full.outcome[:4])
    rest = sweep(x0s, sc1.params, T1, settings=S, chunk_size=2, progress=False, out_dir=d, workers=2)
    for f in full._fields:
        np.testing.assert_array_equal(getattr(full, f), getattr(rest, f), err_msg=f)


def test_two_forced_cpu_devices_give_the_same_rows(sc1, tmp_path):
    # Lanes: two chunks, placed on devices 0 and 1 (one compilation each). lanes=None: one chunk
    # sharded over both devices.
    s = lb.Settings(solver="tsit5", n_save=61, max_steps=20_000)
    x0s = vertical_starts(sc1.params, [-0.6, -0.2, 0.3, 0.7])
    one = {
        "lanes": sweep(x0s, sc1.params, T1, settings=s, chunk_size=2, progress=False),
        "sharded": sweep(x0s, sc1.params, T1, settings=s, chunk_size=4, lanes=None, progress=False),
    }
    np.save(tmp_path / "x0s.npy", x0s)
    code = textwrap.dedent(f"""
        import importlib, jax, numpy as np, lbcs_jax as lb
        sw = importlib.import_module("lbcs_jax.sweep")  # the module (lbcs_jax.sweep is the function)
        assert len(jax.local_devices()) == 2
        x0s = np.load({str(tmp_path / "x0s.npy")!r})
        s = lb.Settings(solver="tsit5", n_save=61, max_steps=20_000)
        p = lb.scenario(1).params
        compiled_for = []  # the devices of each compilation's inputs
        jitted = sw._sweep_rows_jit
        class Spy:
            def lower(self, *a, **k):
                compiled_for.append(sorted(d.id for d in a[0].devices()))
                return jitted.lower(*a, **k)
        sw._sweep_rows_jit = Spy()
        r = sw.sweep(x0s, p, {T1}, settings=s, chunk_size=2, progress=False)
        assert sorted(compiled_for) == [[0], [1]], compiled_for  # two chunks: one compilation per device
        np.savez({str(tmp_path / "lanes.npz")!r}, **r._asdict())
        compiled_for.clear()
        r = sw.sweep(x0s, p, {T1}, settings=s, chunk_size=4, lanes=None, progress=False)
        assert compiled_for == [[0, 1]], compiled_for  # one chunk over both devices
        np.savez({str(tmp_path / "sharded.npz")!r}, **r._asdict())
        # the default chunk without lanes: one chunk, rounded up to be sharded over both devices
        assert (sw._default_chunk(3, None, None, None), sw._default_chunk(300, None, 2, None)) == (4, 150)
        assert sw._default_chunk(40, 16, 2, None) == 32  # with lanes: a chunk per worker, whole lanes
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=600)
    for name, ref in one.items():
        two = np.load(tmp_path / f"{name}.npz")
        np.testing.assert_array_equal(two["outcome"], ref.outcome, err_msg=name)
        # other devices or sharded kernels may round differently: agreement far below the solver tolerance
        np.testing.assert_allclose(two["final_distance"], ref.final_distance, rtol=1e-10, atol=1e-12, err_msg=name)


def test_wilson_interval_known_values():
    # Reference values (Wilson 1927; e.g. Newcombe 1998, Table I): 95 % intervals.
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=5e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=5e-5)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=5e-5)
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=5e-4)


def test_starts_at_the_target_are_all_attracted(sc1):
    x0s = np.tile(np.concatenate([np.asarray(sc1.params.target.tau), np.zeros(9)]), (8, 1))
    res = sweep(x0s, sc1.params, 5.0, settings=S, chunk_size=8, progress=False)
    s = roa_summary(res)
    assert s["roa_fraction"] == 1.0 and s["n_unresolved"] == 0
    assert (s["ci_low"], s["ci_high"]) == pytest.approx(wilson_interval(8, 8))
    assert s["ci_low"] == pytest.approx(0.6756, abs=5e-4)


def test_unresolved_are_counted_separately():
    o = np.array([lb.OUTCOMES.index(k) for k in ["converged", "not_converged", "max_steps", "lyapunov_increase"]])
    res = type("R", (), {"outcome": o})()
    s = roa_summary(res)
    assert (s["n"], s["n_resolved"], s["n_unresolved"], s["n_attracted"]) == (4, 2, 2, 1)
    assert s["roa_fraction"] == 0.5
    assert (s["fraction_if_unresolved_fail"], s["fraction_if_unresolved_succeed"]) == (0.25, 0.75)


def test_samplers_are_seeded_and_stay_in_the_box():
    import jax

    k = jax.random.PRNGKey(3)
    for kind in ("uniform", "lhs"):
        a = sample_box(k, 50, [-1, 0], [1, 2], kind=kind)
        np.testing.assert_array_equal(a, sample_box(k, 50, [-1, 0], [1, 2], kind=kind))
        assert a.shape == (50, 2) and (a[:, 0] >= -1).all() and (a[:, 1] <= 2).all()
    lhs = sample_box(k, 10, [0], [1], kind="lhs")[:, 0]
    assert sorted(np.floor(lhs * 10).astype(int)) == list(range(10))  # one per stratum
    with pytest.raises(ValueError, match="empty sampler box"):
        sample_box(k, 5, [0, 0], [1, 0])


BASE_CFG = {"scenario": 1, "t1": 5.0, "n": 4, "sampler": {"coords": ["z"], "low": [-0.5], "high": [0.5]}}


@pytest.mark.parametrize(
    "patch, pattern",
    [
        ({"colour": 1}, r"unknown config key\(s\) 'colour'"),
        ({"sampler": {"coords": ["z"], "low": [-0.5], "high": [0.5], "kidn": "lhs"}}, r"'sampler.kidn'"),
        ({"params": {"delta": [1, 1, -1, 1, 1, 1]}}, r"config key 'params'.*δ3\) must be > 0"),
        ({"sampler": {"coords": ["z"], "low": [0.5], "high": [0.5]}}, r"'sampler.high': empty sampler box"),
        ({"sampler": {"coords": ["height"], "low": [0], "high": [1]}}, r"'sampler.coords': unknown state name"),
        ({"settings": {"solver": "euler"}}, r"'settings.solver'"),
        ({"settings": {"newton_rtol": -1e-5}}, r"config key 'settings': newton_rtol"),
        ({"n": 0}, r"config key 'n'"),
        ({"lanes": 0}, r"config key 'lanes'"),
    ],
)
def test_bad_configs_name_the_key(patch, pattern):
    with pytest.raises(ValueError, match=pattern):
        validate_config({**BASE_CFG, **patch})


def test_config_with_start_outside_domain_is_refused(tmp_path):
    cfg = validate_config({**BASE_CFG, "state": {"u": 1.5}})
    with pytest.raises(ValueError, match=r"\|u\| = 1.5 >= umax"):
        run_config(cfg, tmp_path, progress=False)


def test_cli_sweep_writes_its_files(tmp_path):
    from lbcs_jax.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text(
        'scenario = 1\nt1 = 30.0\nchunk_size = 4\n[sampler]\nkind = "grid"\ncoords = ["x", "z"]\n'
        "low = [-0.0001, -0.6]\nhigh = [0.0001, -0.2]\nnum = [2, 2]\n[settings]\nmax_steps = 20000\nn_save = 61\n"
        '[rays]\ncoords = ["y", "z"]\ndirections = 2\nr_max = 0.5\nn_bisect = 1\n'
    )
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    for k in ("n", "roa_fraction", "ci_low", "ci_high", "counts", "wall_time_s", "samples_per_s"):
        assert k in s
    assert s["n"] == 4 and sum(s["counts"].values()) == 4
    d = np.load(tmp_path / "o" / "samples.npz")
    assert d["x0s"].shape == (4, 12) and d["outcome"].shape == (4,)
    assert (tmp_path / "o" / "summary.csv").read_text().startswith("key,value")
    # samples.csv is samples.npz as a table: the same rows, floats to the last digit
    rows = list(csv.DictReader((tmp_path / "o" / "samples.csv").open()))
    assert [r["label"] for r in rows] == list(d["label"])
    for col, want in (
        ("final_distance", d["final_distance"]),
        ("max_vel_frac.u", d["max_vel_frac"][:, 2]),
        ("min_D.D3", d["min_D"][:, 2]),
        ("x0.z", d["x0s"][:, 2]),
    ):
        np.testing.assert_array_equal([float(r[col]) for r in rows], want)
    for name in ("outcome_map", "margins_reach", "roa_rays"):
        assert (tmp_path / "o" / f"{name}.png").exists()
    assert len(s["rays"]["low"]) == 2


def test_example_configs_parse():
    from pathlib import Path

    from lbcs_jax.tune_config import load_tune_config

    for f in sorted((Path(__file__).resolve().parents[1] / "studies" / "configs").glob("*.toml")):
        (load_tune_config if f.name.startswith("tune_") else load_config)(f)


@pytest.mark.parametrize("lateral", ["mirror", "full"])
def test_crossing_solver_groups_and_lanes_give_the_rows_of_one_vmap(sc1, lateral):
    # With the mirror model a chunk runs as groups of `lanes` samples, one group after the other: each
    # row must be the row of one vmapped chunk, bit for bit. lateral="full" runs crossing_lanes: the
    # same rows here too (measured bitwise; only required to rounding). Padding is not integrated.
    from lbcs_jax.sweep import broadcast_params, sweep_rows

    rng = np.random.default_rng(0)
    x0s = np.tile(np.asarray(sc1.x0), (5, 1))
    x0s[:, 0], x0s[:, 2], x0s[:, 6:9] = rng.uniform(-1, 1, 5), 85 + rng.uniform(-2, 2, 5), 0.0
    s = lb.Settings(n_save=11, lateral=lateral)
    assert s.solver == "sundman_dp5"
    pb = broadcast_params(sc1.params, 5)
    rows = jax.jit(sweep_rows, static_argnames=("settings", "verify", "lanes"))
    whole = rows(x0s, pb, 0.5, s, verify=None, lanes=None)
    grouped = rows(x0s, pb, 0.5, s, verify=None, lanes=2, n_valid=4)
    for k in whole._fields:
        a, b = np.asarray(getattr(grouped, k))[:4], np.asarray(getattr(whole, k))[:4]
        if lateral == "mirror" or not np.issubdtype(a.dtype, np.floating):
            np.testing.assert_array_equal(a, b, k)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=k)
    assert int(grouped.num_steps[4]) == 0 < int(whole.num_steps[4])  # the padding row was skipped


def test_default_chunk_size_gives_each_worker_chunks_of_whole_lanes_and_at_most_256():
    from lbcs_jax.sweep import default_chunk_size

    cases = {(5, 2): 16, (32, 2): 16, (100, 2): 64, (128, 2): 64, (300, 2): 160, (513, 2): 144, (1000, 2): 256}
    cases |= {(5, 2, 1): 3, (100, 1, 1): 100, (300, 1, 1): 150, (10, 2, 1024): 1024, (10_000, 8, 16): 256}
    for key, size in cases.items():
        assert default_chunk_size(*key[:2], multiple=key[2] if len(key) > 2 else 16) == size, key
    for n in range(1, 2000, 7):
        for w in (1, 2, 3, 8):
            for lanes in (1, 16):
                size = default_chunk_size(n, w, multiple=lanes)
                chunks = -(-n // size)
                assert size % lanes == 0 and lanes <= size <= 256, (n, w, lanes)
                assert chunks <= w * -(-n // (256 * w)), (n, w, lanes)  # never more chunks than the rule's
                if n >= 2 * 256 * w or (lanes == 1 and n % w == 0):
                    assert chunks % w == 0, (n, w, lanes)  # the workers have as many each
    with pytest.raises(ValueError, match="needs n, workers, multiple >= 1"):
        default_chunk_size(0, 2)


def test_default_chunks_use_every_worker_resume_any_folder_and_give_the_same_rows(sc1, tmp_path, monkeypatch):
    def assert_rows_equal(a, b):
        """The integration's own numbers exactly; maxima and end values reduced from the saved states
        in a chunk-shaped kernel to rounding (measured: ≤ 1e-15 relative, in 1–13 of 20 rows)."""
        for f in lb.SweepResult._fields:
            x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
            if f in ("final_distance", "max_angle_frac", "max_vel_frac", "LT", "closest_bound"):
                np.testing.assert_allclose(x, y, rtol=1e-13, atol=0, err_msg=f)
            else:
                np.testing.assert_array_equal(x, y, err_msg=f)

    x0s = vertical_starts(sc1.params, np.linspace(-0.6, 0.5, 20))
    kw = dict(settings=S, progress=False, lanes=4)
    ref = sweep(x0s, sc1.params, 2.0, chunk_size=20, **kw)  # one chunk, the same 4 lanes
    for workers, files in ((2, 2), (1, 1), (None, 3)):
        # lbcs_jax.sweep the module (the package's attribute of that name is the function)
        monkeypatch.setattr(sys.modules["lbcs_jax.sweep"], "default_workers", lambda sharding=None: 3)
        d = tmp_path / f"w{workers}"
        res = sweep(x0s, sc1.params, 2.0, out_dir=d, workers=workers, **kw)
        assert len(list((d / "chunks").glob("chunk_*.npz"))) == files, workers
        assert_rows_equal(res, ref)  # at the same lane width the steps and labels do not depend on the chunks
    # A folder resumes whatever the machine: its own chunk size (here 8, from 3 workers) is reused.
    timing = {}
    again = sweep(x0s, sc1.params, 2.0, out_dir=tmp_path / "wNone", workers=1, timing=timing, **kw)
    assert timing["n_loaded"] == 20 and timing["n_computed"] == 0
    assert_rows_equal(again, ref)
    with pytest.raises(ValueError, match="chunk_size must be a positive integer"):
        sweep(x0s, sc1.params, 2.0, chunk_size=0, **kw)


def test_a_params_batch_of_another_size_than_the_starts_is_one_line(sc1):
    from lbcs_jax.sweep import broadcast_params

    x0s = vertical_starts(sc1.params, [1.0, 2.0])
    batch = broadcast_params(sc1.params, 3)
    with pytest.raises(ValueError, match=r"^params is a batch of shape \(3,\) but x0s has 2 starts") as e:
        lb.sweep(x0s, batch, 1.0, progress=False)
    assert "\n" not in str(e.value)
