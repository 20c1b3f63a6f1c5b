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
    [settings]                   # Settings fields (defaults: lbcs_jax.tune.TUNE_SETTINGS)
    [implementation]             # optional: tune through the implemented loop (lbcs_jax.tune_robust), the
                                 # table of lbcs sweep's (a fixed control_rate_hz required); then
                                 # [train]/[heldout] take n_implementations (default 4 / 6, drawn with
                                 # their seed), [loss] takes RobustWeights fields (margin, violation,
                                 # position, sharpness), and [settings], patience, min_delta and
                                 # checkpoint_every do not apply (no checkpoints: a run starts afresh)

Types are checked strictly by the reader shared with ``lbcs sweep`` (:mod:`lbcs_jax.config_checks`):
booleans are not numbers, integers must be integers, every number must be finite, seeds are in
[0, 2³² − 1], and the memory of one step (all starts × n_save × 12 float64 × (1 + tuned gains)) is
checked against this machine's memory. Every error is one line naming the key and the file.
result.json and grad_check.json are strict JSON (non-finite numbers as ``null``), written atomically.
"""

import json

import jax
import numpy as np

from .config_checks import (
    check_int,
    check_memory,
    check_number,
    check_params_table,
    check_scenario,
    check_seed,
    check_settings_table,
    check_str,
    check_table,
    fail,
    load_validated,
    need,
    prepare_out_dir,
    reject_unknown,
    show_value,
)
from .params import scenario
from .robust_objective import DEFAULT_ROBUST_WEIGHTS, RobustWeights, check_robust_gradient, evaluate_robust, periods
from .robust_tune import tune_robust
from .simulate import simulate
from .store import provenance, write_json
from .sweep_config import check_implementation_table, sample_implementation, sample_states, validate_start_tables
from .tune import (
    DEFAULT_WEIGHTS,
    TUNABLE_GROUPS,
    TUNE_SETTINGS,
    LossWeights,
    check_gradient,
    check_learning_rate,
    make_optimizer,
    parameter_names,
    tune,
)

_TOP = {
    "scenario",
    "t1",
    "groups",
    "gradient",
    "params",
    "state",
    "sampler",
    "train",
    "heldout",
    "loss",
    "implementation",
}
_ROBUST_N_IMPLEMENTATIONS = {"train": 4, "heldout": 6}
"""Implementations drawn per part when ``n_implementations`` is not given (as lb.tune_robust's study)."""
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


def load_tune_config(path) -> dict:
    """Parse and validate a tuning config; return a normalised dict. Every error is a one-line
    ``ValueError`` that names the file and the key (``OSError`` if the file cannot be read)."""
    return load_validated(path, validate_tune_config)


def tune_memory_bytes(n: int, n_save: int, n_theta: int) -> int:
    """Lower bound of what a tuning step allocates: the saved trajectories of all ``n`` starts with
    one forward-mode tangent per tuned gain."""
    return n * n_save * 12 * 8 * (1 + n_theta)


def validate_tune_config(cfg: dict) -> dict:
    """Check every key of a parsed config (``ValueError`` naming the key); normalise it."""
    cfg = check_table(cfg, "")
    reject_unknown(cfg, _TOP, "")
    out = {
        "scenario": check_scenario(cfg.get("scenario", 1)),
        "t1": check_number(cfg.get("t1", 15.0), "t1", gt=0),
    }
    g = cfg.get("groups", ["delta"])
    need(
        isinstance(g, list)
        and g
        and all(isinstance(x, str) and x in TUNABLE_GROUPS for x in g)
        and len(set(g)) == len(g),
        "groups",
        f"must be a list of distinct names from {list(TUNABLE_GROUPS)}, got {show_value(g)}",
    )
    out["groups"] = g
    out["gradient"] = check_str(cfg.get("gradient", "forward"), "gradient", ("forward", "reverse"))

    out["state"], out["sampler"] = validate_start_tables(cfg)
    need(out["sampler"]["kind"] != "grid", "sampler.kind", "tuning draws random starts: grid is not supported")

    robust = "implementation" in cfg
    for part, seed in (("train", 0), ("heldout", 1)):
        need(part in cfg, part, f"a [{part}] table with n is required")
        sec = check_table(cfg[part], part)
        reject_unknown(sec, {"n", "seed"} | ({"n_implementations"} if robust else set()), f"{part}.")
        need("n" in sec, f"{part}.n", "must be a positive integer")
        out[part] = {
            "n": check_int(sec["n"], f"{part}.n", ge=1),
            "seed": check_seed(sec.get("seed", seed), f"{part}.seed"),
        }
        if robust:
            n_imp = sec.get("n_implementations", _ROBUST_N_IMPLEMENTATIONS[part])
            out[part]["n_implementations"] = check_int(n_imp, f"{part}.n_implementations", ge=1)
    need(out["train"]["seed"] != out["heldout"]["seed"], "heldout.seed", "must differ from train.seed")
    if robust:
        return _validate_robust(cfg, out)

    loss = _check_weights(cfg, set(LossWeights._fields) - {"reference"})
    need(loss.get("to_entry", 0) in (0, 1), "loss.to_entry", "must be 0 or 1 (a switch: terms up to the first entry)")
    out["loss"] = DEFAULT_WEIGHTS._replace(**loss)

    out["optimizer"] = _check_optimizer(cfg, _OPT)
    out["settings"] = check_settings_table(cfg.get("settings", {}), TUNE_SETTINGS, exclude=("adjoint",))
    n_theta = sum(len(parameter_names((grp,))) for grp in g)
    nbytes = tune_memory_bytes(out["train"]["n"] + out["heldout"]["n"], out["settings"].n_save, n_theta)
    check_memory(nbytes, "the tuning", ["train.n", "heldout.n", "settings.n_save"])
    out["params"] = _check_params(cfg, out["scenario"])
    return out


def _validate_robust(cfg: dict, out: dict) -> dict:
    """The rest of a config with an ``[implementation]`` table: tuning through the implemented loop."""
    out["implementation"] = table = check_implementation_table(cfg["implementation"])
    need(
        "control_rate_hz" in table["fixed"],
        "implementation.control_rate_hz",
        "must be given as a fixed rate (Hz): the robust objective runs one sampled loop",
    )
    need(
        out["gradient"] == "forward",
        "gradient",
        "must be forward with [implementation] (the sampled loop is a while loop)",
    )
    if "settings" in cfg:
        fail("settings", "does not apply with [implementation] (the sampled loop saves every period)")
    out["loss"] = DEFAULT_ROBUST_WEIGHTS._replace(**_check_weights(cfg, set(RobustWeights._fields)))
    out["optimizer"] = _check_optimizer(cfg, _OPT - {"patience", "min_delta", "checkpoint_every"})
    n_theta = sum(len(parameter_names((grp,))) for grp in out["groups"])
    saved = periods(out["t1"], table["fixed"]["control_rate_hz"]) + 1  # every period is saved
    runs = max(out[p]["n"] * out[p]["n_implementations"] for p in ("train", "heldout"))
    check_memory(runs * saved * 12 * 8 * (1 + n_theta), "the tuning", ["train.n", "train.n_implementations", "t1"])
    out["params"] = _check_params(cfg, out["scenario"])
    return out


def _check_weights(cfg: dict, fields: set) -> dict:
    """The ``[loss]`` table: keys among ``fields``, each a number >= 0, ``sharpness`` > 0."""
    loss = check_table(cfg.get("loss", {}), "loss")
    reject_unknown(loss, fields, "loss.")
    loss = {k: check_number(v, f"loss.{k}", ge=0) for k, v in loss.items()}
    need(loss.get("sharpness", 1.0) > 0, "loss.sharpness", "must be > 0")
    return loss


def _check_optimizer(cfg: dict, keys: set) -> dict:
    """The ``[optimizer]`` table with its defaults (``_OPT_DEFAULTS``), keys among ``keys``; those of
    ``steps``, ``patience``, ``checkpoint_every`` and ``min_delta`` that are allowed are checked."""
    opt = check_table(cfg.get("optimizer", {}), "optimizer")
    reject_unknown(opt, keys, "optimizer.")
    o = {**_OPT_DEFAULTS, **opt}
    o["name"] = check_str(o["name"], "optimizer.name", ("adam", "sgd", "adamw"))
    o["learning_rate"] = check_number(o["learning_rate"], "optimizer.learning_rate", gt=0)
    try:  # adam's step is about the learning rate in log gain: 1e300 would overflow every gain at once
        check_learning_rate(o["learning_rate"], o["name"])
    except ValueError as exc:
        raise ValueError(f"config key 'optimizer.learning_rate': {exc}") from None
    o["schedule"] = check_str(o["schedule"], "optimizer.schedule", ("constant", "cosine", "exponential"))
    if o["clip"] is not None:
        o["clip"] = check_number(o["clip"], "optimizer.clip", gt=0)
    for k in ("steps", "patience", "checkpoint_every"):
        if k in keys:
            o[k] = check_int(o[k], f"optimizer.{k}", ge=1)
    if "min_delta" in keys:
        o["min_delta"] = check_number(o["min_delta"], "optimizer.min_delta", ge=0)
    return o


def _check_params(cfg: dict, n_scenario: int) -> dict:
    """The ``[params]`` table, checked by building the scenario with it."""
    params = check_params_table(cfg.get("params", {}))
    try:
        scenario(n_scenario, **params)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"config key 'params': {exc}") from None
    return params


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


def build_implementations(cfg: dict):
    """(training, held-out) batched implementations of a validated ``[implementation]`` config: the table
    drawn ``n_implementations`` times with each part's seed (:func:`lbcs_jax.sweep_config.sample_implementation`)."""
    return tuple(
        sample_implementation(cfg["implementation"], cfg[p]["n_implementations"], cfg[p]["seed"])[0]
        for p in ("train", "heldout")
    )


def _optimizer_of(o: dict):
    return make_optimizer(
        o["name"], learning_rate=o["learning_rate"], schedule=o["schedule"], steps=o["steps"], clip=o["clip"]
    )


def run_robust_tune_config(cfg: dict, out_dir, *, progress: bool = True) -> dict:
    """A validated config with ``[implementation]``: :func:`lbcs_jax.tune_robust` on the training starts ×
    implementations, then the initial and the best gains on the held-out starts × implementations
    (:func:`lbcs_jax.robust_tune.evaluate_robust`); writes DIR/result.json."""
    out = prepare_out_dir(out_dir)
    params, train, val = build_tune_inputs(cfg)
    imps, val_imps = build_implementations(cfg)
    o = cfg["optimizer"]
    res = tune_robust(
        params,
        train,
        cfg["t1"],
        implementations=imps,
        groups=tuple(cfg["groups"]),
        weights=cfg["loss"],
        optimizer=_optimizer_of(o),
        steps=o["steps"],
        progress=progress,
    )
    held = {
        which: evaluate_robust(p, val, cfg["t1"], val_imps, weights=cfg["loss"])
        for which, p in (("initial", res.initial_params), ("best", res.best_params))
    }
    result = {
        "initial": {"gains": res.gains("initial"), "train": res.history[0], "heldout": held["initial"]},
        "best": {"step": res.best_step, "gains": res.gains("best"), "heldout": held["best"]},
        "steps": res.history[-1]["step"],
        "stopped": res.stopped,
        "wall_time_s": res.wall_time_s,
        "history": res.history,
        "provenance": provenance(),
        "config": {**{k: v for k, v in cfg.items() if k != "loss"}, "loss": cfg["loss"]._asdict()},
    }
    write_json(out / "result.json", result, indent=1)
    return result


def run_tune_config(cfg: dict, out_dir, *, progress: bool = True) -> dict:
    """Run a validated config; write DIR/result.json, DIR/checkpoint/ and figures (with ``[implementation]``:
    :func:`run_robust_tune_config`)."""
    if "implementation" in cfg:
        return run_robust_tune_config(cfg, out_dir, progress=progress)
    out = prepare_out_dir(out_dir)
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
        optimizer=_optimizer_of(o),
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
        "provenance": provenance(),
        "config": {
            **{k: v for k, v in cfg.items() if k not in ("settings", "loss")},
            "settings": cfg["settings"]._asdict(),
            "loss": cfg["loss"]._asdict(),
        },
    }
    write_json(out / "result.json", result, indent=1)
    # Imported here, not at the top: plotting needs matplotlib, which a tuning run does not.
    from .plotting import plot_before_after, plot_tuning

    for name, fig in plot_tuning(h).items():
        fig.savefig(out / f"{name}.png", dpi=110)
    k = min(4, len(val))
    runs = [
        [simulate(x0, p, cfg["t1"], settings=cfg["settings"]) for p in (res.initial_params, res.best_params)]
        for x0 in np.asarray(val[:k])
    ]
    fig = plot_before_after(runs, res.initial_params.target.tau)
    fig.savefig(out / "before_after.png", dpi=110)
    return result


def run_gradient_check(cfg: dict, out_dir, *, step: float = 1e-3) -> dict:
    """``lbcs tune --check-grad``: autodiff vs finite differences at the config's initial gains
    over the training starts; writes DIR/grad_check.json."""
    out = prepare_out_dir(out_dir)
    params, train, _ = build_tune_inputs(cfg)
    if "implementation" in cfg:  # the robust objective's forward-mode gradient, through the implemented loop
        c = check_robust_gradient(
            params,
            train,
            cfg["t1"],
            build_implementations(cfg)[0],
            weights=cfg["loss"],
            groups=tuple(cfg["groups"]),
            step=step,
        )
        write_json(out / "grad_check.json", c, indent=1)
        return c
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
    write_json(out / "grad_check.json", c, indent=1)
    return c
