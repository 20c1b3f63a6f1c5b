"""``lbcs tune CONFIG.toml``: a strict TOML schema for gain tuning, the run, and its files.

Schema (every key optional unless marked; unknown keys are errors that name the key)::

    scenario = 1                 # base parameters: Table 1 (1) or Table 2 (2)
    t1 = 15.0                    # horizon T, s
    groups = ["delta"]           # gain groups to tune: delta, xi, gamma
    gradient = "forward"         # forward | reverse
    [params]                     # make_params overrides, e.g. delta = [...]
    [state]                      # base state (offsets from τ for x, y, z), like lbcs sweep
    [sampler]                    # required: kind, coords, low, high (as in lbcs sweep)
    [train]   n = 16, seed = 0   # training starts
    [heldout] n = 16, seed = 1   # held-out starts (same sampler, another seed)
    [loss]                       # LossWeights fields: position, tilt, margin, effort, sharpness,
                                 # to_entry (0/1: every term only up to the first entry into r_τ)
    [optimizer]                  # name, learning_rate, schedule, clip, steps, patience,
                                 # min_delta, checkpoint_every
    [settings]                   # Settings fields (defaults: lbcs_jax.TUNE_SETTINGS)
"""

import json
import tomllib
from pathlib import Path

import jax

from .params import make_params, scenario
from .simulate import SOLVERS, Settings, _check_settings
from .sweep_config import _need, _unknown, sample_states, validate_start_tables
from .tune import (
    DEFAULT_WEIGHTS,
    TUNABLE_GROUPS,
    TUNE_SETTINGS,
    LossWeights,
    check_gradient,
    make_optimizer,
    tune,
)

_TOP = {"scenario", "t1", "groups", "gradient", "params", "state", "sampler", "train", "heldout", "loss"}
_TOP |= {"optimizer", "settings"}
_OPT = {"name", "learning_rate", "schedule", "clip", "steps", "patience", "min_delta", "checkpoint_every"}
_OPT_DEFAULTS = {
    "name": "adam",
    "learning_rate": 0.1,
    "schedule": "constant",
    "clip": None,
    "steps": 30,
    "patience": 10,
    "min_delta": 0.0,
    "checkpoint_every": 5,
}


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def load_tune_config(path) -> dict:
    """Parse and validate a tuning config; return a normalised dict."""
    with open(path, "rb") as f:
        return validate_tune_config(tomllib.load(f))


def validate_tune_config(cfg: dict) -> dict:
    """Check every key of a parsed config (``ValueError`` naming the key); normalise it."""
    _unknown(cfg, _TOP, "")
    out = {
        "scenario": cfg.get("scenario", 1),
        "t1": float(cfg.get("t1", 15.0)),
        "groups": cfg.get("groups", ["delta"]),
        "gradient": cfg.get("gradient", "forward"),
    }
    _need(out["scenario"] in (1, 2), "scenario", "must be 1 or 2")
    _need(out["t1"] > 0, "t1", "must be > 0")
    g = out["groups"]
    _need(
        isinstance(g, list) and g and all(x in TUNABLE_GROUPS for x in g) and len(set(g)) == len(g),
        "groups",
        f"must be a list of distinct names from {list(TUNABLE_GROUPS)}",
    )
    _need(out["gradient"] in ("forward", "reverse"), "gradient", "must be 'forward' or 'reverse'")

    out["state"], out["sampler"] = validate_start_tables(cfg)
    _need(out["sampler"]["kind"] != "grid", "sampler.kind", "tuning draws random starts: grid is not supported")

    for part, seed in (("train", 0), ("heldout", 1)):
        sec = cfg.get(part)
        _need(isinstance(sec, dict), part, f"a [{part}] table with n is required")
        _unknown(sec, {"n", "seed"}, f"{part}.")
        n, sd = sec.get("n"), sec.get("seed", seed)
        _need(_integer(n) and n > 0, f"{part}.n", "must be a positive integer")
        _need(_integer(sd), f"{part}.seed", "must be an integer")
        out[part] = {"n": n, "seed": sd}
    _need(out["train"]["seed"] != out["heldout"]["seed"], "heldout.seed", "must differ from train.seed")

    loss = cfg.get("loss", {})
    _unknown(loss, set(LossWeights._fields) - {"reference"}, "loss.")
    for k, v in loss.items():
        _need(_number(v) and v >= 0, f"loss.{k}", "must be a number >= 0")
    _need(loss.get("sharpness", 1.0) > 0, "loss.sharpness", "must be > 0")
    _need(loss.get("to_entry", 0) in (0, 1), "loss.to_entry", "must be 0 or 1 (a switch: terms up to the first entry)")
    out["loss"] = DEFAULT_WEIGHTS._replace(**{k: float(v) for k, v in loss.items()})

    opt = cfg.get("optimizer", {})
    _unknown(opt, _OPT, "optimizer.")
    o = {**_OPT_DEFAULTS, **opt}
    _need(o["name"] in ("adam", "sgd", "adamw"), "optimizer.name", "must be adam, sgd or adamw")
    _need(_number(o["learning_rate"]) and o["learning_rate"] > 0, "optimizer.learning_rate", "must be > 0")
    _need(o["schedule"] in ("constant", "cosine", "exponential"), "optimizer.schedule", "constant|cosine|exponential")
    _need(o["clip"] is None or (_number(o["clip"]) and o["clip"] > 0), "optimizer.clip", "must be a number > 0")
    for k in ("steps", "patience", "checkpoint_every"):
        _need(_integer(o[k]) and o[k] > 0, f"optimizer.{k}", "must be a positive integer")
    _need(_number(o["min_delta"]) and o["min_delta"] >= 0, "optimizer.min_delta", "must be a number >= 0")
    out["optimizer"] = o

    params = cfg.get("params", {})
    _unknown(params, set(make_params.__kwdefaults__), "params.")
    out["params"] = params
    st = cfg.get("settings", {})
    _unknown(st, set(Settings._fields) - {"adjoint"}, "settings.")
    if "solver" in st:
        _need(st["solver"] in SOLVERS, "settings.solver", f"must be one of {sorted(SOLVERS)}")
    out["settings"] = TUNE_SETTINGS._replace(**st)
    try:
        _check_settings(out["settings"])
    except ValueError as exc:
        raise ValueError(f"config key 'settings': {exc}") from exc
    try:
        scenario(out["scenario"], **params)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"config key 'params': {exc}") from exc
    return out


def build_tune_inputs(cfg: dict):
    """(params, train starts (n, 12), held-out starts (m, 12)) from a validated config."""
    sc = scenario(cfg["scenario"], **cfg["params"])
    parts = []
    for part in ("train", "heldout"):
        key = jax.random.PRNGKey(cfg[part]["seed"])
        parts.append(sample_states(cfg["sampler"], cfg["state"], cfg[part]["n"], key, sc.params)[2])
    return sc.params, parts[0], parts[1]


def _row_summary(row) -> dict:
    return {"gains": row["gains"], "train_loss": row["train"]["loss"], "heldout_loss": row["val"]["loss"], **row["val"]}


def run_tune_config(cfg: dict, out_dir, progress: bool = True) -> dict:
    """Run a validated config; write DIR/result.json, DIR/checkpoint/ and figures."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params, train, val = build_tune_inputs(cfg)
    o = cfg["optimizer"]
    problem = {k: v for k, v in o.items() if k != "steps"}  # more steps continue a finished run
    res = tune(
        params,
        train,
        val,
        cfg["t1"],
        groups=tuple(cfg["groups"]),
        settings=cfg["settings"],
        weights=cfg["loss"],
        optimizer=make_optimizer(o["name"], o["learning_rate"], o["schedule"], o["steps"], o["clip"]),
        steps=o["steps"],
        patience=o["patience"],
        min_delta=o["min_delta"],
        gradient=cfg["gradient"],
        checkpoint_dir=out / "checkpoint",
        checkpoint_every=o["checkpoint_every"],
        progress=progress,
        problem_id=json.dumps(problem, sort_keys=True),
    )
    h = res.history
    best = next(r for r in h if r["step"] == res.best_step)
    result = {
        "initial": {**_row_summary(h[0]), "gains": res.gains("initial")},  # exact, not exp(log(·))
        "best": {"step": res.best_step, **_row_summary(best)},
        "final": {"step": h[-1]["step"], **_row_summary(h[-1])},
        "steps": h[-1]["step"],
        "stopped": res.stopped,
        "wall_time_s": res.wall_time_s,  # summed over resumes
        "history": h,
        "devices": [str(d) for d in jax.local_devices()],
        "config": {
            **{k: v for k, v in cfg.items() if k not in ("settings", "loss")},
            "settings": cfg["settings"]._asdict(),
            "loss": cfg["loss"]._asdict(),
        },
    }
    (out / "result.json").write_text(json.dumps(result, indent=1, default=float))
    from .plotting import plot_before_after, plot_tuning

    for name, fig in plot_tuning(h).items():
        fig.savefig(out / f"{name}.png", dpi=110)
    k = min(4, len(val))
    fig = plot_before_after(val[:k], res.initial_params, res.best_params, cfg["t1"], cfg["settings"])
    fig.savefig(out / "before_after.png", dpi=110)
    return result


def run_gradient_check(cfg: dict, out_dir, step: float = 1e-3) -> dict:
    """``lbcs tune --check-grad``: autodiff vs finite differences at the config's initial gains
    over the training starts; writes DIR/grad_check.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params, train, _ = build_tune_inputs(cfg)
    c = check_gradient(
        params,
        train,
        cfg["t1"],
        settings=cfg["settings"],
        weights=cfg["loss"],
        groups=tuple(cfg["groups"]),
        step=step,
        gradient=cfg["gradient"],
    )
    (out / "grad_check.json").write_text(json.dumps(c, indent=1))
    return c
