"""Bad input is refused with one line naming the key and the file (issue 16, items 4–8 CLI parts).

Every case goes through ``lbcs_jax.cli.main`` and must fail in validation, before any integration:
the exit status is the documented one (2 bad input, 3 partial, 4 OS error, 130 interrupted),
stderr is one line ``lbcs: error: ...``, and no empty output folder is left behind.
"""

import json
import math
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import lbcs_jax as lb
import lbcs_jax.sweep_config as sc_mod
from lbcs_jax.cli import main
from lbcs_jax.store import jsonable as to_strict_json
from lbcs_jax.store import write_json
from lbcs_jax.sweep_config import remove_empty_dirs

SWEEP_TOP = {"scenario": "1", "t1": "2.0", "n": "4"}
SWEEP_SAMPLER = {"coords": '["y", "z"]', "low": "[-0.5, -0.5]", "high": "[0.5, 0.5]"}


def toml(top: dict, sections: dict) -> str:
    lines = [f"{k} = {v}" for k, v in top.items()]
    for name, body in sections.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {v}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def sweep_toml(top=None, **sections) -> str:
    t = {**SWEEP_TOP, **(top or {})}
    s = {"sampler": {**SWEEP_SAMPLER, **sections.pop("sampler", {})}, **sections}
    return toml({k: v for k, v in t.items() if v is not None}, s)


def tune_toml(top=None, **sections) -> str:
    s = {
        "sampler": {"coords": '["x"]', "low": "[-1.0]", "high": "[1.0]"},
        "train": {"n": "2"},
        "heldout": {"n": "2"},
    }
    for k, v in sections.items():
        s[k] = {**s.get(k, {}), **v}
    return toml({"t1": "1.0", **(top or {})}, s)


def one_line_error(capsys, rc, want_rc, *needles):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == want_rc, err
    assert len(lines) == 1 and lines[0].startswith("lbcs: error: "), err
    for s in needles:
        assert s in lines[0], (s, lines[0])
    return lines[0]


def run_config_case(tmp_path, capsys, command, text, key, want_rc=2, extra=()):
    cfg = tmp_path / "case.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    rc = main([command, str(cfg), "--out", str(out), "--no-progress", *extra])
    line = one_line_error(capsys, rc, want_rc, str(cfg))
    assert f"'{key}'" in line, line
    assert not out.exists()  # validation comes before the output folder
    return line


SWEEP_CASES = {
    "t1 = [2.0]": (sweep_toml({"t1": "[2.0]"}), "t1"),
    "t1 = true": (sweep_toml({"t1": "true"}), "t1"),
    "t1 = inf": (sweep_toml({"t1": "inf"}), "t1"),
    "t1 = nan": (sweep_toml({"t1": "nan"}), "t1"),
    't1 = "two"': (sweep_toml({"t1": '"two"'}), "t1"),
    "t1 = 0": (sweep_toml({"t1": "0"}), "t1"),
    "params = 3": (sweep_toml({"params": "3"}), "params"),
    "settings = 3": (sweep_toml({"settings": "3"}), "settings"),
    "gains = 3": (sweep_toml({"gains": "3"}), "gains"),
    "rays = 3": (sweep_toml({"rays": "3"}), "rays"),
    "state = 3": (sweep_toml({"state": "3"}), "state"),
    "sampler = 3": (toml(SWEEP_TOP, {}).replace("n = 4", "n = 4\nsampler = 3"), "sampler"),
    '"delta[2]" = ["a", "b"]': (sweep_toml(gains={'"delta[2]"': '["a", "b"]'}), "gains.delta[2]"),
    '"delta[2]" = [2.0, 1.0]': (sweep_toml(gains={'"delta[2]"': "[2.0, 1.0]"}), "gains.delta[2]"),
    '"delta[9]" = [1.0, 2.0]': (sweep_toml(gains={'"delta[9]"': "[1.0, 2.0]"}), "gains.delta[9]"),
    "delta = [1.0, 2.0] (no index)": (sweep_toml(gains={"delta": "[1.0, 2.0]"}), "gains.delta"),
    "kappa[0] (not a gain)": (sweep_toml(gains={'"kappa[0]"': "[1.0, 2.0]"}), "gains.kappa[0]"),
    "n = true": (sweep_toml({"n": "true"}), "n"),
    "n = 4.0": (sweep_toml({"n": "4.0"}), "n"),
    "n = 0": (sweep_toml({"n": "0"}), "n"),
    "n = 10**15 (memory)": (sweep_toml({"n": str(10**15)}), "n"),
    "n = 2**70 (beyond int64)": (sweep_toml({"n": str(2**70)}), "n"),
    "seed = 1e20": (sweep_toml({"seed": "1e20"}), "seed"),
    "seed = 2**64": (sweep_toml({"seed": str(2**64)}), "seed"),
    "seed = -1": (sweep_toml({"seed": "-1"}), "seed"),
    "seed = true": (sweep_toml({"seed": "true"}), "seed"),
    "chunk_size = 0": (sweep_toml({"chunk_size": "0"}), "chunk_size"),
    "lanes = true": (sweep_toml({"lanes": "true"}), "lanes"),
    "verify = 1": (sweep_toml({"verify": "1"}), "verify"),
    "scenario = true": (sweep_toml({"scenario": "true"}), "scenario"),
    "scenario = 1.0": (sweep_toml({"scenario": "1.0"}), "scenario"),
    "scenario = 3": (sweep_toml({"scenario": "3"}), "scenario"),
    'relative_to_target = "no"': (sweep_toml(sampler={"relative_to_target": '"no"'}), "sampler.relative_to_target"),
    'coords = ["z", "z"]': (sweep_toml(sampler={"coords": '["z", "z"]'}), "sampler.coords"),
    'coords = "z"': (sweep_toml(sampler={"coords": '"z"'}), "sampler.coords"),
    "coords = [1, 2]": (sweep_toml(sampler={"coords": "[1, 2]"}), "sampler.coords"),
    'low = ["a", 0]': (sweep_toml(sampler={"low": '["a", 0.0]'}), "sampler.low"),
    "low = [-inf, 0]": (sweep_toml(sampler={"low": "[-inf, 0.0]"}), "sampler.low"),
    "high = [0.5] (length)": (sweep_toml(sampler={"high": "[0.5]"}), "sampler.high"),
    "kind = 3": (sweep_toml(sampler={"kind": "3"}), "sampler.kind"),
    "num without grid": (sweep_toml(sampler={"num": "[2, 2]"}), "sampler.num"),
    "grid num = [2.0, 2]": (sweep_toml({"n": None}, sampler={"kind": '"grid"', "num": "[2.0, 2]"}), "sampler.num"),
    "grid num = [1, 2]": (sweep_toml({"n": None}, sampler={"kind": '"grid"', "num": "[1, 2]"}), "sampler.num"),
    "grid changes n": (sweep_toml(sampler={"kind": '"grid"', "num": "[3, 3]"}), "n"),
    "grid num huge (memory)": (
        sweep_toml({"n": None}, sampler={"kind": '"grid"', "num": f"[{10**8}, {10**8}]"}),
        "n",
    ),
    "rays.n_bisect = -3": (sweep_toml(rays={"n_bisect": "-3"}), "rays.n_bisect"),
    "rays.n_bisect = 2.5": (sweep_toml(rays={"n_bisect": "2.5"}), "rays.n_bisect"),
    "rays.directions = true": (sweep_toml(rays={"directions": "true"}), "rays.directions"),
    "rays.r_max = inf": (sweep_toml(rays={"r_max": "inf"}), "rays.r_max"),
    'rays.coords = ["z", "z"]': (sweep_toml(rays={"coords": '["z", "z"]'}), "rays.coords"),
    'rays.coords = ["z"]': (sweep_toml(rays={"coords": '["z"]'}), "rays.coords"),
    "state.x = true": (sweep_toml(state={"x": "true"}), "state.x"),
    'state.x = "a"': (sweep_toml(state={"x": '"a"'}), "state.x"),
    "params.m = true": (sweep_toml(params={"m": "true"}), "params.m"),
    "params.m = inf": (sweep_toml(params={"m": "inf"}), "params.m"),
    'params.delta = ["a", ...]': (sweep_toml(params={"delta": '["a", 1, 1, 1, 1, 1]'}), "params.delta"),
    "params.delta = [1.0] (length)": (sweep_toml(params={"delta": "[1.0]"}), "params.delta"),
    "params.delta3 < 0": (sweep_toml(params={"delta": "[1, 1, -1, 1, 1, 1]"}), "params"),
    "settings.max_steps = 1.5": (sweep_toml(settings={"max_steps": "1.5"}), "settings.max_steps"),
    "settings.max_steps = 2**40": (sweep_toml(settings={"max_steps": str(2**40)}), "settings.max_steps"),
    'settings.rtol = "x"': (sweep_toml(settings={"rtol": '"x"'}), "settings.rtol"),
    "settings.rtol = inf": (sweep_toml(settings={"rtol": "inf"}), "settings.rtol"),
    "settings.rtol = true": (sweep_toml(settings={"rtol": "true"}), "settings.rtol"),
    "settings.rtol = 0": (sweep_toml(settings={"rtol": "0"}), "settings"),
    'settings.solver = ["a"]': (sweep_toml(settings={"solver": '["a"]'}), "settings.solver"),
    'settings.solver = "euler"': (sweep_toml(settings={"solver": '"euler"'}), "settings.solver"),
    'settings.formulation = "x"': (sweep_toml(settings={"formulation": '"x"'}), "settings"),
    "settings.n_save = 1e9": (sweep_toml(settings={"n_save": "1e9"}), "settings.n_save"),
    "settings.n_save = 10**12 (memory)": (sweep_toml(settings={"n_save": str(10**12)}), "settings.n_save"),
    "settings.colour (unknown)": (sweep_toml(settings={"colour": "1"}), "settings.colour"),
    "colour (unknown)": (sweep_toml({"colour": "1"}), "colour"),
}


@pytest.mark.parametrize("case", list(SWEEP_CASES))
def test_sweep_config_case(case, tmp_path, capsys):
    text, key = SWEEP_CASES[case]
    line = run_config_case(tmp_path, capsys, "sweep", text, key)
    if "memory" in case:
        assert "GiB" in line and "memory" in line


TUNE_CASES = {
    "optimizer.learning_rate = inf": (tune_toml(optimizer={"learning_rate": "inf"}), "optimizer.learning_rate"),
    "optimizer.learning_rate = true": (tune_toml(optimizer={"learning_rate": "true"}), "optimizer.learning_rate"),
    "optimizer.clip = nan": (tune_toml(optimizer={"clip": "nan"}), "optimizer.clip"),
    "optimizer.steps = 1.5": (tune_toml(optimizer={"steps": "1.5"}), "optimizer.steps"),
    "optimizer.min_delta = inf": (tune_toml(optimizer={"min_delta": "inf"}), "optimizer.min_delta"),
    "optimizer.name = 3": (tune_toml(optimizer={"name": "3"}), "optimizer.name"),
    "optimizer = 3": (tune_toml({"optimizer": "3"}), "optimizer"),
    "loss.position = inf": (tune_toml(loss={"position": "inf"}), "loss.position"),
    "loss.tilt = true": (tune_toml(loss={"tilt": "true"}), "loss.tilt"),
    "loss = 3": (tune_toml({"loss": "3"}), "loss"),
    "train.n = true": (tune_toml(train={"n": "true"}), "train.n"),
    "train.seed = 1e20": (tune_toml(train={"seed": "1e20"}), "train.seed"),
    "heldout.seed = 2**64": (tune_toml(heldout={"seed": str(2**64)}), "heldout.seed"),
    "train.n = 10**13 (memory)": (tune_toml(train={"n": str(10**13)}), "train.n"),
    "t1 = true": (tune_toml({"t1": "true"}), "t1"),
    "t1 = inf": (tune_toml({"t1": "inf"}), "t1"),
    "scenario = true": (tune_toml({"scenario": "true"}), "scenario"),
    'groups = ["delta", "delta"]': (tune_toml({"groups": '["delta", "delta"]'}), "groups"),
    "groups = [[1]]": (tune_toml({"groups": "[[1]]"}), "groups"),
    "gradient = 3": (tune_toml({"gradient": "3"}), "gradient"),
    "params = 3": (tune_toml({"params": "3"}), "params"),
    "settings = 3": (tune_toml({"settings": "3"}), "settings"),
    'settings.rtol = "x"': (tune_toml(settings={"rtol": '"x"'}), "settings.rtol"),
    "settings.max_steps = 1.5": (tune_toml(settings={"max_steps": "1.5"}), "settings.max_steps"),
    "settings.adjoint (not tunable)": (tune_toml(settings={"adjoint": '"forward"'}), "settings.adjoint"),
    'sampler.relative_to_target = "no"': (
        tune_toml(sampler={"relative_to_target": '"no"'}),
        "sampler.relative_to_target",
    ),
}


@pytest.mark.parametrize("case", list(TUNE_CASES))
def test_tune_config_case(case, tmp_path, capsys):
    text, key = TUNE_CASES[case]
    run_config_case(tmp_path, capsys, "tune", text, key)


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_toml_syntax_error_names_the_file(command, tmp_path, capsys):
    cfg = tmp_path / "broken.toml"
    cfg.write_text("t1 = = 2\n")
    rc = main([command, str(cfg), "--out", str(tmp_path / "out")])
    one_line_error(capsys, rc, 2, str(cfg), "invalid TOML", "line 1")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("what", ["missing", "folder", "binary"])
def test_unreadable_config_is_bad_input(what, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    if what == "folder":
        cfg.mkdir()
    elif what == "binary":
        cfg.write_bytes(b"\xff\xfe\x00t1 = 2")
    rc = main(["sweep", str(cfg), "--out", str(tmp_path / "out")])
    one_line_error(capsys, rc, 2, str(cfg))
    assert not (tmp_path / "out").exists()


def test_example_configs_still_load():
    from lbcs_jax.sweep_config import load_config
    from lbcs_jax.tune_config import load_tune_config

    for f in sorted((Path(__file__).resolve().parents[1] / "studies" / "configs").glob("*.toml")):
        (load_tune_config if f.name.startswith("tune_") else load_config)(f)


# ---- CLI flags ---------------------------------------------------------------------------------

FLAG_CASES = {
    "--t1 inf": (["simulate", "--scenario", "1", "--t1", "inf"], "--t1"),
    "--t1 nan": (["simulate", "--scenario", "1", "--t1", "nan"], "--t1"),
    "--t1 0": (["simulate", "--scenario", "1", "--t1", "0"], "--t1"),
    "--t1 -1": (["simulate", "--scenario", "1", "--t1", "-1"], "--t1"),
    "--rtol inf": (["simulate", "--scenario", "1", "--rtol", "inf"], "--rtol"),
    "--rtol 0": (["simulate", "--scenario", "1", "--rtol", "0"], "--rtol"),
    "--atol nan": (["simulate", "--scenario", "1", "--atol", "nan"], "--atol"),
    "--max-steps 0": (["simulate", "--scenario", "1", "--max-steps", "0"], "--max-steps"),
    "--max-steps 2**40": (["simulate", "--scenario", "1", "--max-steps", str(2**40)], "--max-steps"),
    "--n-save 1": (["simulate", "--scenario", "1", "--n-save", "1"], "--n-save"),
    "--n-save 10**15 (memory)": (["simulate", "--scenario", "1", "--n-save", str(10**15)], "--n-save"),
    "certify --t1 inf": (["certify", "--scenario", "1", "--t1", "inf"], "--t1"),
    "certify --angle-max inf": (["certify", "--scenario", "1", "--angle-max", "inf", "0.5", "0.5"], "--angle-max"),
    "reproduce --t1 inf": (["reproduce", "--t1", "inf"], "--t1"),
    "reproduce --rtol inf": (["reproduce", "--rtol", "inf"], "--rtol"),
    "--set rtoll=1": (["simulate", "--scenario", "1", "--set", "rtoll=1"], "--set"),
    "--set rtol=abc": (["simulate", "--scenario", "1", "--set", "rtol=abc"], "--set rtol"),
    "--set solver=euler": (["simulate", "--scenario", "1", "--set", "solver=euler"], "--set solver"),
    "--set icoeff=0": (["simulate", "--scenario", "1", "--set", "icoeff=0"], "--set"),
    "--set pcoeff": (["simulate", "--scenario", "1", "--set", "pcoeff"], "--set"),
    "reproduce --set formulation=natural": (["reproduce", "--set", "formulation=natural"], "--set"),
}


def test_set_reaches_every_settings_field():
    from lbcs_jax.cli import build_parser
    from lbcs_jax.cli_options import apply_set as _apply_set
    from lbcs_jax.cli_options import settings_from as _settings_from

    args = build_parser().parse_args(
        ["simulate", "--scenario", "1", "--out", "x", "--set", "formulation=physical", "--set", "pcoeff=0.3"]
        + ["--set", "newton_rtol=1e-5", "--set", "newton_atol=none", "--set", "n_save=11", "--set", "lyap_atol=1e-8"]
    )
    s = _settings_from(args, lb.Settings())
    assert (s.formulation, s.pcoeff, s.newton_rtol, s.newton_atol, s.n_save, s.lyap_atol) == (
        "physical",
        0.3,
        1e-5,
        None,
        11,
        1e-8,
    )
    assert _apply_set(lb.Settings(), ["pcoeff=0.3", "pcoeff=none"]).pcoeff is None  # the last one wins
    natural = build_parser().parse_args(["simulate", "--scenario", "1", "--out", "x", "--formulation", "natural"])
    assert _settings_from(natural, lb.Settings()).solver == "kvaerno5"  # the formulation's default solver
    for field in lb.Settings._fields:  # every field can be set to its own default
        v = getattr(lb.Settings(), field)
        raw = "none" if v is None else (v if isinstance(v, str) else repr(v))
        assert _apply_set(lb.Settings(), [f"{field}={raw}"]) == lb.Settings()


@pytest.mark.parametrize("case", list(FLAG_CASES))
def test_bad_numeric_flag(case, tmp_path, capsys):
    argv, flag = FLAG_CASES[case]
    out = tmp_path / "out"
    rc = main([*argv, "--out", str(out)])
    one_line_error(capsys, rc, 2, f"option '{flag}'")
    assert not out.exists()


GOOD_SWEEP = sweep_toml()
GOOD_TUNE = tune_toml()


@pytest.mark.parametrize(
    "command, text, extra, flag",
    [
        ("sweep", GOOD_SWEEP, ["--workers", "0"], "--workers"),
        ("tune", GOOD_TUNE, ["--fd-step", "inf"], "--fd-step"),
        ("tune", GOOD_TUNE, ["--grad-tol", "nan"], "--grad-tol"),
        ("tune", GOOD_TUNE, ["--steps", "0"], "--steps"),
    ],
    ids=["sweep --workers 0", "tune --fd-step inf", "tune --grad-tol nan", "tune --steps 0"],
)
def test_bad_flag_of_a_config_command(command, text, extra, flag, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc = main([command, str(cfg), "--out", str(tmp_path / "out"), *extra])
    one_line_error(capsys, rc, 2, f"option '{flag}'")
    assert not (tmp_path / "out").exists()


def test_usage_error_is_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--scenario", "1", "--t1", "two", "--out", "x"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lbcs: error: argument --t1"), err


def test_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["simulate", "--scenario", "1", "--t1", "1", "--out", ""])
    one_line_error(capsys, rc, 2, "'--out'")
    cfg = tmp_path / "c.toml"
    cfg.write_text(GOOD_SWEEP)
    rc = main(["sweep", str(cfg), "--out", ""])
    one_line_error(capsys, rc, 2, "'--out'")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_help_documents_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for s in ("2 bad input", "3 partial result", "4 OS error", "130 interrupted", "null"):
        assert s in out


# ---- OS errors, partial results, interrupts -----------------------------------------------------


@pytest.fixture
def good_sweep(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(GOOD_SWEEP)
    return cfg


def _no_run(*a, **k):
    raise AssertionError("the run must not start")


@pytest.mark.parametrize("where", ["existing file", "below a file", "read-only place", "unwritable folder"])
def test_out_that_cannot_be_written_is_an_os_error_before_any_run(where, good_sweep, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sc_mod, "run_config", _no_run)
    f = tmp_path / "afile"
    f.write_text("x")
    if where == "existing file":
        out = f
    elif where == "below a file":
        out = f / "sub"
    elif where == "read-only place":
        out = Path("/sys/lbcs-test-out")
        if not Path("/sys").is_dir():
            pytest.skip("needs /sys (Linux), where no one may create folders")
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o500)
        if os.access(out, os.W_OK):
            pytest.skip("permissions are not enforced for this user (root)")
    try:
        rc = main(["sweep", str(good_sweep), "--out", str(out), "--no-progress"])
    finally:
        if where == "unwritable folder":
            out.chmod(0o700)
    one_line_error(capsys, rc, 4, str(out))
    assert f.read_text() == "x"


def test_unwritable_existing_folder_even_as_root(good_sweep, capsys, monkeypatch):
    # sysfs refuses new files even for root: the probe file must catch it before the run
    if sys.platform != "linux" or not Path("/sys/kernel").is_dir():
        pytest.skip("needs Linux sysfs")
    monkeypatch.setattr(sc_mod, "run_config", _no_run)
    rc = main(["sweep", str(good_sweep), "--out", "/sys/kernel", "--no-progress"])
    one_line_error(capsys, rc, 4, "/sys/kernel", "cannot write")


def test_partial_sweep_exits_3(good_sweep, tmp_path, capsys, monkeypatch):
    def partial(cfg, out, **kw):
        s = {"complete": False, "n": 2, "roa_fraction": None, "samples_per_s": 1.0}
        write_json(Path(out) / "summary.json", s)
        return s

    monkeypatch.setattr(sc_mod, "run_config", partial)
    out = tmp_path / "o"
    rc = main(["sweep", str(good_sweep), "--out", str(out), "--no-progress"])
    one_line_error(capsys, rc, 3, "partial", "2 of 4", "summary.json")
    assert json.loads((out / "summary.json").read_text())["complete"] is False


@pytest.mark.parametrize(
    "exc, code, needle",
    [
        (KeyboardInterrupt(), 130, "interrupted"),
        (PermissionError(13, "Permission denied", "o/samples.npz"), 4, "Permission denied"),
        (OSError(28, "No space left on device"), 4, "No space left"),
        (ValueError("x0s is outside D(L): |u| = 1.5 >= umax = 1.0"), 2, "outside D(L)"),
    ],
)
def test_errors_during_the_run_are_one_line_and_leave_no_empty_folder(
    exc, code, needle, good_sweep, tmp_path, capsys, monkeypatch
):
    def boom(cfg, out, **kw):
        (Path(out) / "chunks").mkdir()  # an empty folder of the run's own: removed too
        raise exc

    monkeypatch.setattr(sc_mod, "run_config", boom)
    out = tmp_path / "a" / "b"
    rc = main(["sweep", str(good_sweep), "--out", str(out), "--no-progress"])
    one_line_error(capsys, rc, code, needle)
    assert not (tmp_path / "a").exists()


def test_existing_out_folder_is_kept(good_sweep, tmp_path, capsys, monkeypatch):
    out = tmp_path / "mine"
    out.mkdir()

    def boom(cfg, o, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(sc_mod, "run_config", boom)
    assert main(["sweep", str(good_sweep), "--out", str(out)]) == 130
    capsys.readouterr()
    assert out.is_dir()


def test_start_outside_the_domain_leaves_no_folder(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(sweep_toml(state={"u": "1.5"}))
    out = tmp_path / "new" / "out"
    rc = main(["sweep", str(cfg), "--out", str(out), "--no-progress"])
    one_line_error(capsys, rc, 2, "outside D(L)")
    assert not (tmp_path / "new").exists()


def test_remove_empty_dirs_never_removes_files(tmp_path):
    a = tmp_path / "a"
    (a / "b" / "c").mkdir(parents=True)
    (a / "keep.txt").write_text("x")
    remove_empty_dirs([a])
    assert (a / "keep.txt").exists() and not (a / "b").exists()


# ---- plotting with too few valid points (item 4) ------------------------------------------------


@pytest.mark.parametrize("n_valid", [0, 1])
def test_plot_trajectory_with_too_few_valid_points(n_valid, tmp_path):
    from lbcs_jax import scenario
    from lbcs_jax.plotting import plot_trajectory

    valid = np.zeros(5, bool)
    valid[:n_valid] = True
    xs = np.full((5, 12), np.nan)
    xs[0] = 0.0
    traj = SimpleNamespace(
        valid=valid, ts=np.linspace(0, 1, 5), xs=xs, L=np.ones(5), label="max_steps", outcome=np.asarray(3)
    )
    fig = plot_trajectory(traj, scenario(1).params, title="t")
    text = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
    assert ("no saved point" if n_valid == 0 else "only one saved point") in text
    fig.savefig(tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 0


def test_plot_trajectory_drops_non_finite_valid_points(tmp_path):
    from lbcs_jax import scenario
    from lbcs_jax.plotting import plot_trajectory

    xs = np.zeros((4, 12))
    xs[:, 2] = [1.0, 2.0, np.inf, np.nan]
    traj = SimpleNamespace(valid=np.ones(4, bool), ts=np.arange(4.0), xs=xs, L=np.ones(4), label="nonfinite")
    fig = plot_trajectory(traj, scenario(1).params)
    assert len(fig.axes) >= 6
    fig.savefig(tmp_path / "p.png")


# ---- strict JSON and atomic files ---------------------------------------------------------------


def _strict_loads(text):
    def bad(c):
        raise ValueError(f"non-standard JSON constant {c}")

    return json.loads(text, parse_constant=bad)


def test_json_out_is_strict_and_atomic(tmp_path):
    obj = {
        "a": math.nan,
        "b": [math.inf, -math.inf, 1.5],
        "c": np.float64("nan"),
        "d": np.arange(3),
        "e": (np.int64(2), np.bool_(True)),
        "f": np.array([1.0, np.inf]),
        3: None,
    }
    p = write_json(tmp_path / "s.json", obj)
    got = _strict_loads(p.read_text())
    assert got == {
        "a": None,
        "b": [None, None, 1.5],
        "c": None,
        "d": [0, 1, 2],
        "e": [2, True],
        "f": [1.0, None],
        "3": None,
    }
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.json"]  # no temporary file left
    assert to_strict_json(np.float32(2.5)) == 2.5


def test_simulate_with_no_valid_saved_point_writes_files_and_a_figure(tmp_path, capsys):
    # issue 16 item 4: this crashed in plotting; one step of Tsit5 (compiling dominates the time)
    argv = ["simulate", "--scenario", "1", "--t1", "2", "--max-steps", "1", "--solver", "tsit5", "--n-save", "11"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert "outcome: max_steps" in capsys.readouterr().out
    s = _strict_loads((tmp_path / "summary.json").read_text())
    assert s["outcome"] == "max_steps" and s["t1"] == 2.0
    assert (tmp_path / "trajectory.png").stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json", "trajectory.npz", "trajectory.png"]


def test_set_solver_or_formulation_without_lateral_falls_back_to_full_as_the_flags_do():
    """The CLI's default is the mirror model (crossing solver, barrier coordinates): a diffrax solver or
    another formulation by --set gets lateral full, as --solver/--formulation do; with --lateral mirror
    the combination is refused in one line."""
    from lbcs_jax.cli import build_parser
    from lbcs_jax.cli_options import settings_from as _settings_from
    from lbcs_jax.reproduce import REPRODUCE_SETTINGS

    def settings(*extra):
        return _settings_from(
            build_parser().parse_args(["simulate", "--scenario", "1", "--out", "x", *extra]), REPRODUCE_SETTINGS
        )

    assert settings().lateral == "mirror"
    for flags in (["--solver", "tsit5"], ["--set", "solver=tsit5"], ["--set", "formulation=physical"]):
        assert settings(*flags).lateral == "full", flags
    assert settings("--set", "solver=sundman_dp8").lateral == "mirror"
    # decided after every pair: the last --set of a key wins, whatever came before
    for flags in (
        ["--set", "solver=tsit5", "--set", "solver=sundman_dp8"],
        ["--solver", "tsit5", "--set", "solver=sundman_dp5"],
    ):
        assert settings(*flags).lateral == "mirror", flags
    assert settings("--set", "formulation=physical", "--set", "formulation=barrier").lateral == "mirror"
    assert settings("--set", "lateral=full").lateral == "full"
    for flags in (
        ["--lateral", "mirror", "--set", "solver=tsit5"],
        ["--set", "lateral=mirror", "--set", "solver=tsit5"],
        ["--set", "solver=tsit5", "--set", "lateral=mirror"],
    ):
        with pytest.raises(ValueError, match="needs a crossing solver"):
            settings(*flags)


# ---- issue 37: messages that name the file, option or value and the real reason ------------------


def test_set_a_float_for_an_integer_setting_says_integer_not_the_bound(tmp_path, capsys):
    rc = main(["simulate", "--scenario", "1", "--out", str(tmp_path / "o"), "--set", "max_steps=1e3"])
    line = one_line_error(capsys, rc, 2, "option '--set max_steps'", "must be an integer", "1000.0")
    assert "<=" not in line and "decimal point or exponent" in line


@pytest.mark.parametrize("value", ["-1", "0"])
def test_set_rtol_not_positive_says_greater_than_zero(value, tmp_path, capsys):
    rc = main(["simulate", "--scenario", "1", "--out", str(tmp_path / "o"), "--set", f"rtol={value}"])
    line = one_line_error(capsys, rc, 2, "rtol must be a number > 0")
    assert ">= 0" not in line


def test_certify_with_an_angle_limit_so_small_it_overflows_names_the_value(tmp_path, capsys):
    rc = main(["certify", "--scenario", "1", "--angle-max", "1e-300", "0.5", "0.5"])
    line = one_line_error(capsys, rc, 2, "option '--angle-max'", "1e-300", "overflow")
    assert "infs or NaNs" not in line


def test_a_utf8_bom_in_a_config_is_stripped(tmp_path):
    from lbcs_jax.sweep_config import load_config
    from lbcs_jax.tune_config import load_tune_config

    for text, load in ((GOOD_SWEEP, load_config), (GOOD_TUNE, load_tune_config)):
        plain, bom = tmp_path / "plain.toml", tmp_path / "bom.toml"
        plain.write_text(text)
        bom.write_bytes(b"\xef\xbb\xbf" + text.encode())
        assert load(bom) == load(plain)


def test_merge_of_a_finished_unsharded_folder_does_not_advise_shard_k_n(tmp_path, capsys):
    d = tmp_path / "whole"
    d.mkdir()
    atomic_npz = d / "samples.npz"
    np.savez(atomic_npz, outcome=np.zeros(2))
    write_json(d / "summary.json", {"complete": True, "n": 2})
    rc = main(["merge", str(d), "--out", str(tmp_path / "m")])
    line = one_line_error(capsys, rc, 2, str(d), "not a shard", "nothing to merge")
    assert "--shard K/N" not in line
    assert not (tmp_path / "m").exists()


def test_disk_full_names_the_file_being_written(good_sweep, tmp_path, capsys, monkeypatch):
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", full)
    out = tmp_path / "o"
    rc = main(["sweep", str(good_sweep), "--out", str(out), "--no-progress"])
    line = one_line_error(capsys, rc, 4, str(out / "chunks" / "inputs.npz"), "No space left on device")
    assert "[Errno" not in line
    assert not [p for p in (out / "chunks").iterdir() if p.name != ".lock"]  # no temporary left


def test_chunks_a_plain_file_is_named(good_sweep, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "chunks").write_text("not a folder")
    rc = main(["sweep", str(good_sweep), "--out", str(out), "--no-progress"])
    line = one_line_error(capsys, rc, 4, str(out / "chunks"), "not a folder")
    assert "File exists" not in line
    assert (out / "chunks").read_text() == "not a folder"


@pytest.mark.parametrize("kind", ["dangling", "looping", "dangling parent"])
def test_a_broken_symlink_as_out_is_named_with_the_reason(kind, good_sweep, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sc_mod, "run_config", _no_run)
    link = tmp_path / "link"
    if kind == "looping":
        link.symlink_to(link)
    else:
        link.symlink_to(tmp_path / "nowhere")
    out = link / "sub" if kind == "dangling parent" else link
    rc = main(["sweep", str(good_sweep), "--out", str(out), "--no-progress"])
    why = "loops" if kind == "looping" else "does not exist"
    line = one_line_error(capsys, rc, 4, str(link), "symbolic link", why)
    assert "File exists" not in line
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()


def test_tune_learning_rate_that_overflows_the_gains_is_refused_up_front(tmp_path, capsys):
    text = tune_toml(optimizer={"learning_rate": "1e300"})
    line = run_config_case(tmp_path, capsys, "tune", text, "optimizer.learning_rate")
    assert "must be < 709.8 for adam" in line and "overflows float64" in line
