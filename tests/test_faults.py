"""Fault injection on the files the tool writes (issue 16): killed writes, damaged, foreign,
swapped and missing files, two runs in one folder. Each case must end in a clear message naming
the file or in a correct recompute whose rows equal an uninterrupted run's bit for bit."""

import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.store import FolderLock, StoredFileError, StoredFileWarning, atomic_savez, load_npz
from lbcs_jax.sweep import SweepResult, place, sample_box

S = lb.Settings(solver="tsit5", rtol=1e-6, atol=1e-8, n_save=11, max_steps=3000)
T1 = 0.5
KW = dict(chunk_size=2, lanes=2, progress=False, workers=1)


def _starts(params, seed):
    import jax

    return place(np.zeros(12), ["x", "y", "z"], sample_box(jax.random.PRNGKey(seed), 4, [-1] * 3, [1] * 3), params)


@pytest.fixture(scope="module")
def ref(sc1):
    """Uninterrupted rows for two different input sets (seed 0 and seed 1)."""
    return {seed: lb.sweep(_starts(sc1.params, seed), sc1.params, T1, settings=S, **KW) for seed in (0, 1)}


def _same(a: SweepResult, b: SweepResult):
    for f in SweepResult._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), err_msg=f)


def _run(sc1, d, seed=0):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = lb.sweep(_starts(sc1.params, seed), sc1.params, T1, settings=S, out_dir=d, **KW)
    return res, [str(x.message) for x in w if issubclass(x.category, StoredFileWarning)]


def test_missing_inputs_file_and_other_seed_recompute_instead_of_mixing(sc1, ref, tmp_path):
    d = tmp_path / "d"
    _run(sc1, d, 0)
    (d / "chunks" / "inputs.npz").unlink()
    res, warned = _run(sc1, d, 1)  # other starts into the same folder
    _same(res, ref[1])
    assert len(warned) == 2 and all("belongs to other inputs" in m and "recomputing chunk" in m for m in warned)
    assert "chunk_00000.npz" in warned[0]


def test_a_copied_chunk_is_recognised_by_its_rows(sc1, ref, tmp_path):
    d = tmp_path / "d"
    _run(sc1, d)
    c = d / "chunks"
    (c / "chunk_00001.npz").write_bytes((c / "chunk_00000.npz").read_bytes())
    res, warned = _run(sc1, d)
    _same(res, ref[0])
    assert len(warned) == 1 and "chunk_00001.npz holds rows [0, 2]" in warned[0]


@pytest.mark.parametrize(
    "damage",
    ["truncate", "garbage", "empty", "pickle", "missing_field"],
)
def test_a_damaged_chunk_is_named_and_recomputed(sc1, ref, tmp_path, damage):
    d = tmp_path / "d"
    _run(sc1, d)
    f = d / "chunks" / "chunk_00001.npz"
    if damage == "truncate":
        f.write_bytes(f.read_bytes()[:200])
    elif damage == "garbage":
        f.write_bytes(os.urandom(500))
    elif damage == "empty":
        f.write_bytes(b"")
    elif damage == "pickle":
        np.savez(f, outcome=np.array([object(), 1], dtype=object))
    else:
        z = dict(np.load(f))
        z.pop("t_end")
        np.savez(f, **z)
    res, warned = _run(sc1, d)
    _same(res, ref[0])
    assert len(warned) == 1 and str(f) in warned[0] and "recomputing chunk 1" in warned[0]
    assert "\n" not in warned[0]
    res2, warned2 = _run(sc1, d)  # the recomputed chunk was written back
    _same(res2, ref[0])
    assert not warned2


def test_a_damaged_inputs_file_is_rewritten_and_a_foreign_one_refused(sc1, ref, tmp_path):
    d = tmp_path / "d"
    _run(sc1, d)
    inputs = d / "chunks" / "inputs.npz"
    inputs.write_bytes(inputs.read_bytes()[:100])
    res, warned = _run(sc1, d)
    _same(res, ref[0])
    assert len(warned) == 1 and "inputs.npz cannot be read" in warned[0]
    assert load_npz(inputs, fields=("fingerprint",))  # readable again
    with pytest.raises(
        ValueError, match=r"holds chunks of a different sweep; use another output folder \(--out, out_dir"
    ):
        lb.sweep(_starts(sc1.params, 1), sc1.params, T1, settings=S, out_dir=d, **KW)


def test_two_runs_cannot_share_a_folder_and_a_dead_runs_claim_does_not_block(sc1, ref, tmp_path):
    d = tmp_path / "d"
    (d / "chunks").mkdir(parents=True)
    with FolderLock(d / "chunks"):
        with pytest.raises(StoredFileError, match=f"in use by another run \\(pid {os.getpid()}"):
            lb.sweep(_starts(sc1.params, 0), sc1.params, T1, settings=S, out_dir=d, **KW)
    with FolderLock(d / "chunks"):  # released on exit
        pass
    # A run killed while it held the claim leaves the file behind; the kernel has dropped its lock.
    # The holder says when it holds the claim (polling by taking the claim ourselves would race it).
    script = (
        "import sys, time; from lbcs_jax.store import FolderLock; FolderLock(sys.argv[1]).__enter__(); "
        "print('held', flush=True); time.sleep(120)"
    )
    holder = subprocess.Popen([sys.executable, "-c", script, str(d / "chunks")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held", "the holder never took the claim"
        with pytest.raises(StoredFileError, match=f"in use by another run \\(pid {holder.pid} on "):
            with FolderLock(d / "chunks"):
                pass
    finally:  # killed however the checks end: it would hold the claim for 120 s
        holder.kill()
        holder.wait()
        holder.stdout.close()
    res, _ = _run(sc1, d)
    _same(res, ref[0])


def test_atomic_savez_leaves_the_old_file_when_the_write_fails(tmp_path, monkeypatch):
    f = tmp_path / "a.npz"
    atomic_savez(f, x=np.arange(3))

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_savez(f, x=np.arange(5))
    np.testing.assert_array_equal(load_npz(f)["x"], np.arange(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]  # no temporary left behind


# A small sweep of 4 starts in 2 chunks of 2 lanes (Tsit5, 0.5 s): the runs that are killed, signalled or
# pointed at bad folders below.
_CONFIG = textwrap.dedent(
    """
    t1 = 0.5
    n = 4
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
)

_KILLER = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    import lbcs_jax.store as store
    point, k = sys.argv[1], int(sys.argv[2])
    calls = {"n": 0}
    real_replace, real_savez = store.os.replace, np.savez

    def replace(src, dst):
        calls["n"] += point == "before_replace"
        if point == "before_replace" and calls["n"] == k:
            os.kill(os.getpid(), signal.SIGKILL)  # the temporary is complete, the target untouched
        real_replace(src, dst)

    def savez(f, *args, **arrays):
        calls["n"] += point == "mid_write"
        if point == "mid_write" and calls["n"] == k:
            out = f if hasattr(f, "write") else open(f if str(f).endswith(".npz") else f"{f}.npz", "wb")
            out.write(b"PK\\x03\\x04 half a file")
            out.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        real_savez(f, *args, **arrays)

    store.os.replace, np.savez = replace, savez
    from lbcs_jax.cli import main
    sys.exit(main(sys.argv[3:]))
    """
)


# writes in order: inputs.npz, chunk 0, chunk 1, samples.npz
KILL_POINTS = [("before_replace", 1), ("before_replace", 2), ("before_replace", 4)]
KILL_POINTS += [("mid_write", 1), ("mid_write", 3), ("mid_write", 4)]


@pytest.mark.parametrize(("point", "k"), KILL_POINTS)
def test_kill_minus_9_at_a_write_then_rerun_equals_an_uninterrupted_run(tmp_path, capsys, point, k):
    cfg = tmp_path / "c.toml"
    cfg.write_text(_CONFIG)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    args = ["sweep", str(cfg), "--out", str(tmp_path / "d"), "--no-progress", "--workers", "1"]
    killed = subprocess.run([sys.executable, "-c", _KILLER, point, str(k), *args], env=env, capture_output=True)
    assert killed.returncode == -9, killed.stderr.decode()[-2000:]
    from lbcs_jax.cli import main

    capsys.readouterr()
    assert main(args) == 0
    # An atomic write never leaves half a file in place: nothing had to be recomputed as unreadable.
    assert "cannot be read" not in capsys.readouterr().err
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "clean"), "--no-progress", "--workers", "1"]) == 0
    a, b = np.load(tmp_path / "d" / "samples.npz"), np.load(tmp_path / "clean" / "samples.npz")
    for f in SweepResult._fields:
        np.testing.assert_array_equal(a[f], b[f], err_msg=f)
    d = tmp_path / "d"
    leftovers = [p.name for p in [*d.iterdir(), *(d / "chunks").iterdir()] if ".tmp" in p.name]
    assert len(leftovers) <= 1  # at most the killed write's temporary, which nothing reads


def test_a_damaged_tuning_checkpoint_is_one_clear_error(tmp_path):
    p = lb.scenario(1, delta=(1000.0, 1000.0, 1000.0, 2.0, 1.0, 5.0)).params
    x0s = np.zeros((1, 12))
    x0s[0, :3] = np.asarray(p.target.tau) + 0.2
    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "checkpoint.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="checkpoint.npz cannot be read .*delete it to start this tuning run over"):
        lb.tune(p, x0s, x0s, 1.0, steps=1, checkpoint_dir=ck, progress=False)


def test_the_cli_reports_a_recomputed_chunk_in_one_line(tmp_path, capsys):
    from lbcs_jax.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text(
        'n = 4\nt1 = 0.5\nchunk_size = 2\nlanes = 2\n[sampler]\ncoords = ["x"]\nlow = [-0.5]\nhigh = [0.5]\n'
        '[settings]\nsolver = "tsit5"\nrtol = 1e-6\natol = 1e-8\nn_save = 11\nmax_steps = 3000\n'
    )
    args = ["sweep", str(cfg), "--out", str(tmp_path / "d"), "--no-progress", "--workers", "1"]
    assert main(args) == 0
    (tmp_path / "d" / "chunks" / "chunk_00000.npz").write_bytes(b"junk")
    capsys.readouterr()
    assert main(args) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lbcs: warning: ") and "chunk_00000.npz cannot be read" in err[0]


# ---- signals, folders of another run, messages that name the file -------------------------------


# SIGTERM (what SLURM's scancel and time limit send) right after chunk 0 is in place (the 2nd write)
_TERMINATOR = textwrap.dedent(
    """
    import os, signal, sys
    import lbcs_jax.store as store
    calls = {"n": 0}
    real_replace = store.os.replace

    def replace(src, dst):
        real_replace(src, dst)
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    store.os.replace = replace
    from lbcs_jax.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


def test_sigterm_ends_a_sweep_in_one_line_with_status_143_and_the_rerun_resumes(tmp_path, capsys):
    from lbcs_jax.cli import EXIT_TERMINATED, main

    cfg = tmp_path / "c.toml"
    cfg.write_text(_CONFIG)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    args = ["sweep", str(cfg), "--out", str(tmp_path / "d"), "--no-progress", "--workers", "1"]
    p = subprocess.run([sys.executable, "-c", _TERMINATOR, *args], env=env, capture_output=True, text=True)
    assert EXIT_TERMINATED == 143 and p.returncode == 143, p.stderr[-2000:]
    assert p.stderr.strip().splitlines() == ["lbcs: error: terminated (SIGTERM); rerun the same command to resume"], (
        p.stderr[-2000:]
    )
    assert (tmp_path / "d" / "chunks" / "chunk_00000.npz").exists()
    assert not (tmp_path / "d" / "samples.npz").exists()
    capsys.readouterr()
    assert main(args) == 0
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "clean"), "--no-progress", "--workers", "1"]) == 0
    a, b = np.load(tmp_path / "d" / "samples.npz"), np.load(tmp_path / "clean" / "samples.npz")
    for f in SweepResult._fields:
        np.testing.assert_array_equal(a[f], b[f], err_msg=f)


def test_sigterm_handler_is_restored_after_main(tmp_path, capsys):
    import signal

    from lbcs_jax.cli import main

    before = signal.getsignal(signal.SIGTERM)
    main(["certify", "--scenario", "1"])
    assert signal.getsignal(signal.SIGTERM) is before


def test_two_tuning_runs_cannot_share_a_folder(tmp_path, capsys):
    from lbcs_jax.cli import main

    cfg = tmp_path / "t.toml"
    cfg.write_text(
        't1 = 1.0\n[sampler]\ncoords = ["x"]\nlow = [-1.0]\nhigh = [1.0]\n[train]\nn = 2\n[heldout]\nn = 2\n'
    )
    out = tmp_path / "o"
    (out / "checkpoint").mkdir(parents=True)
    script = (
        "import sys, time; from lbcs_jax.store import FolderLock; FolderLock(sys.argv[1]).__enter__(); "
        "print('held', flush=True); time.sleep(120)"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", script, str(out / "checkpoint")], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held", "the holder never took the claim"
        capsys.readouterr()
        rc = main(["tune", str(cfg), "--out", str(out), "--no-progress", "--steps", "1"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert f"{out / 'checkpoint'} is in use by another run (pid {holder.pid} on " in err[0], err
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    assert not (out / "result.json").exists()


def test_a_resume_with_one_gain_changed_is_refused_or_recomputed_never_mixed(sc1, ref, tmp_path):
    other = sc1.params._replace(gains=sc1.params.gains._replace(delta=sc1.params.gains.delta.at[0].set(0.02)))
    d = tmp_path / "d"
    _run(sc1, d, 0)
    with pytest.raises(ValueError, match="holds chunks of a different sweep"):  # same starts, one gain changed
        lb.sweep(_starts(sc1.params, 0), other, T1, settings=S, out_dir=d, **KW)
    (d / "chunks" / "inputs.npz").unlink()  # then only the chunks' own fingerprints can tell
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = lb.sweep(_starts(sc1.params, 0), other, T1, settings=S, out_dir=d, **KW)
    warned = [str(x.message) for x in w if issubclass(x.category, StoredFileWarning)]
    assert len(warned) == 2 and all("belongs to other inputs" in m for m in warned)
    _same(res, lb.sweep(_starts(sc1.params, 0), other, T1, settings=S, **KW))
