"""Shards of one sweep (``lbcs sweep --shard K/N``, ``lbcs merge``): merged = a single run, bit for bit,
also when the shards come from N separate processes; every way shard folders can fail to make one
sweep is refused in one line (exit status 2)."""

import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbcs_jax.cli import main
from lbcs_jax.shard import load_shard, merge_shards, parse_shard, run_shard, shard_rows
from lbcs_jax.store import StoredFileError, atomic_savez, load_npz
from lbcs_jax.sweep import SweepResult
from lbcs_jax.sweep_config import load_config, run_config

# 7 samples in 4 chunks of 2: the last chunk is padded (one sample), shard 3/3 holds two chunks.
CONFIG = """
t1 = 0.5
n = 7
seed = {seed}
chunk_size = 2
lanes = 2
[sampler]
coords = ["x", "y", "z"]
low = [-1.0, -1.0, -1.0]
high = [1.0, 1.0, 1.0]
[settings]
solver = "tsit5"
rtol = 1e-6
atol = 1e-8
n_save = 11
max_steps = 3000
"""
# Differ between a merge and a single run: timing, devices, provenance and the merge's own record.
TIMING_KEYS = {"wall_time_s", "compute_s", "load_s", "samples_per_s", "devices", "provenance", "merged"}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A single run and shards 1..3 of 3 computed by three separate processes at once."""
    d = tmp_path_factory.mktemp("shard")
    for seed in (0, 1):
        (d / f"c{seed}.toml").write_text(CONFIG.format(seed=seed))
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "lbcs_jax.cli", "sweep", str(d / "c0.toml"), "--shard", f"{k}/3"]
            + ["--out", str(d / f"s{k}"), "--no-progress", "--workers", "1"],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for k in (1, 2, 3)
    ]
    cfg = load_config(d / "c0.toml")
    run_config(cfg, d / "single", progress=False, workers=1)
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err.decode()[-2000:]
    return d, cfg


def _same_files(a, b):
    """Every field of two samples.npz files: same names, dtypes, shapes and bytes."""
    za, zb = np.load(a), np.load(b)
    assert sorted(za.files) == sorted(zb.files)
    for f in za.files:
        x, y = za[f], zb[f]
        assert (x.dtype, x.shape) == (y.dtype, y.shape), f
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f") and x.tobytes() == y.tobytes(), f


def _same_summary(a, b):
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert {k: v for k, v in sa.items() if k not in TIMING_KEYS} == {
        k: v for k, v in sb.items() if k not in TIMING_KEYS
    }
    return sb


def test_shards_of_three_processes_merge_into_the_single_run_bit_for_bit(study, capsys):
    d, cfg = study
    assert [load_shard(d / f"s{k}")["rows"] for k in (1, 2, 3)] == [(0, 2), (2, 4), (4, 7)]
    assert main(["merge", str(d / "s3"), str(d / "s1"), str(d / "s2"), "--out", str(d / "m")]) == 0  # any order
    assert "merged 3 shard(s)" in capsys.readouterr().out
    _same_files(d / "single" / "samples.npz", d / "m" / "samples.npz")
    s = _same_summary(d / "single", d / "m")
    assert s["merged"]["n_shards"] == 3 and s["n"] == 7 and s["complete"] is True
    assert (d / "m" / "summary.csv").read_text().splitlines()[1:4] == (
        (d / "single" / "summary.csv").read_text().splitlines()[1:4]
    )
    for name in ("outcome_map", "margins_reach"):
        assert (d / "m" / f"{name}.png").exists()


@pytest.mark.parametrize("n_shards", [1, 4])
def test_shards_computed_in_one_process_merge_into_the_single_run(study, tmp_path, n_shards):
    d, cfg = study
    dirs = [tmp_path / f"s{k}" for k in range(1, n_shards + 1)]
    for k, sd in enumerate(dirs, 1):
        s = run_shard(cfg, sd, shard=(k, n_shards), progress=False, workers=1)
        assert s["shard"]["k"] == k and s["n"] == s["shard"]["rows"][1] - s["shard"]["rows"][0]
    merge_shards(dirs[::-1], tmp_path / "m")
    _same_files(d / "single" / "samples.npz", tmp_path / "m" / "samples.npz")
    _same_summary(d / "single", tmp_path / "m")


def test_shard_rows_are_whole_chunks_covering_the_sweep_once():
    for n in (1, 2, 7, 8, 33, 1000):
        for chunk in (1, 2, 3, 256):
            m = -(-n // chunk)
            for n_shards in sorted({1, 2, 3, m}):
                if n_shards > m:
                    continue
                rows = [shard_rows(n, chunk, k, n_shards) for k in range(1, n_shards + 1)]
                assert rows[0][0] == 0 and rows[-1][1] == n
                assert all(a[1] == b[0] for a, b in zip(rows, rows[1:], strict=False))
                assert all(lo < hi and lo % chunk == 0 for lo, hi in rows)
                sizes = [-(-(hi - lo) // chunk) for lo, hi in rows]  # chunks per shard
                assert max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError, match=r"shard 5/5: the sweep has only 4 chunk\(s\).*at most 4 shards"):
        shard_rows(7, 2, 5, 5)
    assert parse_shard(" 2/3 ") == (2, 3)
    for bad in ("0/3", "4/3", "3", "a/b", "-1/2", "1/0", ""):
        with pytest.raises(ValueError, match=r"option '--shard': must be K/N with integers 1 <= K <= N"):
            parse_shard(bad)


def _props(n):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None)


@_props(300)
@given(n=st.integers(1, 5000), chunk=st.integers(1, 300), data=st.data())
def test_shard_rows_partition_any_sweep_into_whole_chunks(n, chunk, data):
    # Property (issue 20): for every n, chunk size and shard count, the shards cover each sample
    # exactly once, in whole chunks, with sizes that differ by at most one chunk.
    m = math.ceil(n / chunk)
    n_shards = data.draw(st.integers(1, min(m, 64)), label="n_shards")
    cover = np.zeros(n, int)
    sizes = []
    for k in range(1, n_shards + 1):
        lo, hi = shard_rows(n, chunk, k, n_shards)
        assert lo % chunk == 0 and lo < hi
        cover[lo:hi] += 1
        sizes.append(math.ceil((hi - lo) / chunk))
    assert np.all(cover == 1) and sum(sizes) == m and max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError, match="a shard is at least one whole chunk"):
        shard_rows(n, chunk, 1, m + 1)


@pytest.mark.parametrize("n_shards", [1, 2, 3, 4])
@_props(1)
@given(order=st.randoms(use_true_random=False))
def test_sharded_equals_unsharded_for_any_shard_count_and_merge_order(study, n_shards, order):
    # Property (issue 20): merging the shards of a sweep, in any order, gives the single run's files.
    d, cfg = study
    with tempfile.TemporaryDirectory() as tmp:
        dirs = [Path(tmp) / f"s{k}" for k in range(1, n_shards + 1)]
        for k, sd in enumerate(dirs, 1):
            run_shard(cfg, sd, shard=(k, n_shards), progress=False, workers=1)
        order.shuffle(dirs)
        merge_shards(dirs, Path(tmp) / "m")
        _same_files(d / "single" / "samples.npz", Path(tmp) / "m" / "samples.npz")
        _same_summary(d / "single", Path(tmp) / "m")


def _refused(argv, capsys, pattern):
    """The CLI refuses ``argv`` with exit status 2 and one line matching ``pattern``."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lbcs: error: "), err
    assert re.search(pattern, err[0]), err[0]


def test_merge_refuses_shards_that_do_not_make_one_sweep(study, tmp_path, capsys):
    d, cfg = study
    s1, s2, s3 = (str(d / f"s{k}") for k in (1, 2, 3))
    out = tmp_path / "m"
    m = ["--out", str(out)]
    run_shard(load_config(d / "c1.toml"), tmp_path / "seed1", shard=(1, 3), progress=False, workers=1)
    _refused(["merge", str(tmp_path / "seed1"), s2, s3, *m], capsys, r"seed1 and .*s2 belong to different sweeps")
    _refused(["merge", s1, s3, *m], capsys, r"missing shard\(s\) 2/3: 2 of the sweep's 3 shards given")
    _refused(["merge", s1, s2, s2, s3, *m], capsys, r"shard 2/3 is given twice: .*s2 and .*s2")
    shutil.copytree(s2, tmp_path / "copy")
    _refused(["merge", s1, s2, str(tmp_path / "copy"), s3, *m], capsys, r"shard 2/3 is given twice")
    run_shard(cfg, tmp_path / "half", shard=(1, 2), progress=False, workers=1)  # rows [0, 4): overlaps s1, s2
    _refused(["merge", str(tmp_path / "half"), s2, s3, *m], capsys, r"shard 1/2 but .*shard 2/3: .* overlap")
    _refused(["merge", s1, s2, s3, "--out", s2], capsys, r"output folder .*s2' is shard 2/3: merge into another")
    _refused(["merge", str(tmp_path / "nowhere"), *m], capsys, r"nowhere' is not a shard folder \(no such folder\)")
    assert not out.exists()  # nothing written, and the folder the failed merge created is gone


def test_merge_refuses_an_unfinished_shard_until_it_is_resumed(study, tmp_path, capsys):
    d, cfg = study
    s = run_shard(cfg, tmp_path / "s3", shard=(3, 3), progress=False, max_chunks=1, workers=1)
    assert s["complete"] is False and not (tmp_path / "s3" / "shard.npz").exists()
    args = ["merge", str(d / "s1"), str(d / "s2"), str(tmp_path / "s3"), "--out", str(tmp_path / "m")]
    _refused(args, capsys, r"s3 holds no finished shard \(no shard.npz\): run its 'lbcs sweep CONFIG --shard K/N")
    cfg_file = str(d / "c0.toml")
    assert main(["sweep", cfg_file, "--shard", "3/3", "--out", str(tmp_path / "s3"), "--no-progress"]) == 0
    assert main(args) == 0  # resumed from its chunk files
    _same_files(d / "single" / "samples.npz", tmp_path / "m" / "samples.npz")


def test_merge_refuses_a_damaged_or_edited_shard_file(study, tmp_path, capsys):
    d, _ = study
    good = load_npz(d / "s2" / "shard.npz")

    def variant(name, **change):
        shutil.copytree(d / "s2", tmp_path / name)
        atomic_savez(tmp_path / name / "shard.npz", **{**good, **change})
        return ["merge", str(d / "s1"), str(tmp_path / name), str(d / "s3"), "--out", str(tmp_path / "m")]

    args = variant("junk")
    (tmp_path / "junk" / "shard.npz").write_bytes(b"not a zip file")
    _refused(args, capsys, r"junk/shard.npz cannot be read")
    args = variant("cut")
    data = (tmp_path / "cut" / "shard.npz").read_bytes()
    (tmp_path / "cut" / "shard.npz").write_bytes(data[: len(data) // 2])
    _refused(args, capsys, r"cut/shard.npz cannot be read")
    outcome = good["outcome"].copy()
    outcome[0] = 1 - outcome[0]
    _refused(variant("edited", outcome=outcome), capsys, r"edited/shard.npz is damaged: its rows do not match")
    _refused(variant("moved", rows=np.asarray([0, 2])), capsys, r"moved/shard.npz holds rows \[0, 2\), not shard 2/3")
    del good["checksum"]
    shutil.copytree(d / "s2", tmp_path / "old")
    atomic_savez(tmp_path / "old" / "shard.npz", **good)
    with pytest.raises(StoredFileError, match=r"old/shard.npz lacks checksum"):
        load_shard(tmp_path / "old")
    assert not (tmp_path / "m").exists()
    assert set(SweepResult._fields) <= set(good)


def test_sweep_refuses_a_bad_shard_option_in_one_line(study, tmp_path, capsys):
    d, _ = study
    cfg = str(d / "c0.toml")
    out = tmp_path / "o"
    for bad in ("0/3", "4/3", "two/3"):
        _refused(["sweep", cfg, "--shard", bad, "--out", str(out)], capsys, r"option '--shard': must be K/N")
    _refused(["sweep", cfg, "--shard", "5/5", "--out", str(out)], capsys, r"only 4 chunk\(s\) .*at most 4 shards")
    assert not out.exists()
    # a shard folder holds one shard: another shard of the sweep into it is refused by its chunk files
    _refused(["sweep", cfg, "--shard", "2/3", "--out", str(d / "s1"), "--no-progress"], capsys, r"different sweep")


def test_run_configs_writes_the_files_of_run_config(study):
    """``run_configs`` (the ROA study's runner, which writes in a background thread) writes a folder as
    ``run_config`` does, bit for bit, and yields its summary (the order and the errors: the stub tests
    below)."""
    import lbcs_jax.sweep_config as sc

    d, cfg = study
    (got,) = sc.run_configs([(cfg, d / "rc0")], progress=False, workers=1)
    assert got["n"] == 7 and got["complete"] is True
    _same_files(d / "single" / "samples.npz", d / "rc0" / "samples.npz")
    _same_summary(d / "single", d / "rc0")
    assert {p.name for p in (d / "rc0").iterdir()} == {p.name for p in (d / "single").iterdir()}


@pytest.fixture
def stub_runs(monkeypatch):
    """``run_configs`` with its sweep and its write replaced by stubs that log what runs when: the sweep
    of a config named ``bad-sweep`` raises, the write of one named ``bad-write`` raises, and the write
    of run 0 waits (up to 5 s) for run 1's sweep to start and logs whether it did."""
    import threading

    import lbcs_jax.sweep_config as sc

    log, started = [], {}

    def sweep(cfg, x0s, pb, out, **kw):
        log.append(f"sweep {cfg['name']}")
        started.setdefault(cfg["name"], threading.Event()).set()
        if cfg["name"] == "bad-sweep":
            raise RuntimeError("sweep failed")
        return None, {"name": cfg["name"]}

    def write(cfg, out, inputs, res, summary):
        if cfg["name"] == "r0":
            log.append(f"r1 swept meanwhile: {started.setdefault('r1', threading.Event()).wait(5)}")
        if cfg["name"] == "bad-write":
            raise OSError("cannot write bad-write")
        log.append(f"wrote {cfg['name']}")
        return summary

    monkeypatch.setattr(sc, "build_inputs", lambda cfg: (None,) * 5)
    monkeypatch.setattr(sc, "run_inputs", sweep)
    monkeypatch.setattr(sc, "write_outputs", write)
    return sc, log


def test_run_configs_writes_a_run_while_the_next_sweeps_and_every_swept_run(stub_runs, tmp_path):
    """Planted: a runner that wrote each run before the next sweep logs "r1 swept meanwhile: False"
    (after 5 s); one that yielded run i before submitting run i + 1's write would leave r1 unwritten
    when the caller stops after r0."""
    sc, log = stub_runs
    jobs = [({"name": f"r{i}"}, tmp_path / f"r{i}") for i in range(3)]
    runs = sc.run_configs(jobs)
    assert next(runs) == {"name": "r0"}
    runs.close()  # the caller stops after the first run
    assert log == ["sweep r0", "sweep r1", "r1 swept meanwhile: True", "wrote r0", "wrote r1"]


def test_run_configs_raises_a_write_error_and_a_sweep_error_with_the_pending_write(stub_runs, tmp_path):
    sc, log = stub_runs
    jobs = [({"name": n}, tmp_path / n) for n in ("bad-write", "r1", "r2")]
    with pytest.raises(OSError, match="cannot write bad-write"):
        list(sc.run_configs(jobs))
    assert "wrote r1" in log  # run 1 had swept: it is written before the error leaves
    jobs = [({"name": n}, tmp_path / n) for n in ("bad-write", "bad-sweep")]
    with pytest.raises(RuntimeError, match="sweep failed") as err:
        list(sc.run_configs(jobs))
    assert err.value.__notes__ == ["writing a run's files failed too: cannot write bad-write"]


def test_merge_refuses_an_out_folder_of_another_sweep_and_leaves_it_untouched(study, tmp_path, capsys):
    d, _ = study
    shards = [str(d / f"s{k}") for k in (1, 2, 3)]
    other = tmp_path / "other"
    run_config(load_config(d / "c1.toml"), other, progress=False, workers=1)  # a finished run of another sweep
    before = {p.relative_to(other): p.read_bytes() for p in sorted(other.rglob("*")) if p.is_file()}
    _refused(["merge", *shards, "--out", str(other)], capsys, r"other' holds another sweep's files \(chunks, samples")
    assert {p.relative_to(other): p.read_bytes() for p in sorted(other.rglob("*")) if p.is_file()} == before
    # a folder this sweep was merged into before may be merged into again
    assert main(["merge", *shards, "--out", str(tmp_path / "m")]) == 0
    assert main(["merge", *shards, "--out", str(tmp_path / "m")]) == 0
    _same_files(d / "single" / "samples.npz", tmp_path / "m" / "samples.npz")


def test_merge_refuses_a_shard_of_the_same_starts_with_one_gain_changed(study, tmp_path, capsys):
    d, _ = study
    (tmp_path / "g.toml").write_text(CONFIG.format(seed=0) + "[params]\ndelta = [0.02, 0.05, 1000.0, 2.0, 1.0, 5.0]\n")
    run_shard(load_config(tmp_path / "g.toml"), tmp_path / "g1", shard=(1, 3), progress=False, workers=1)
    args = ["merge", str(tmp_path / "g1"), str(d / "s2"), str(d / "s3"), "--out", str(tmp_path / "m")]
    _refused(args, capsys, r"g1 and .*s2 belong to different sweeps")
    # the shard folder itself refuses the other gains' chunks
    _refused(
        ["sweep", str(tmp_path / "g.toml"), "--shard", "1/3", "--out", str(d / "s1"), "--no-progress"],
        capsys,
        r"different sweep",
    )
