"""Gradient-based tuning of the LbCS gains (δ, optionally ξ and γ) with optax: :func:`tune` steps
θ = log(gains) on the objective of :mod:`lbcs_jax.tune_loss` (whose names are re-exported here), with
early stopping on a validation batch, checkpoints that resume bit for bit, and a folder lock.
"""

import hashlib
import json
import math
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .params import Params
from .simulate import Settings
from .store import FolderLock, StoredFileError, atomic_savez, atomic_write_text, load_npz

# re-exported: the objective's names, as lbcs_jax.tune has always offered them
from .tune_loss import DEFAULT_WEIGHTS as DEFAULT_WEIGHTS
from .tune_loss import TERMS as TERMS
from .tune_loss import TUNABLE_GROUPS as TUNABLE_GROUPS
from .tune_loss import TUNE_SETTINGS as TUNE_SETTINGS
from .tune_loss import BatchLoss as BatchLoss
from .tune_loss import LossWeights as LossWeights
from .tune_loss import batch_loss as batch_loss
from .tune_loss import batch_summary as batch_summary
from .tune_loss import check_gradient as check_gradient
from .tune_loss import eval_batch as eval_batch
from .tune_loss import evaluate as evaluate
from .tune_loss import loss_and_grad as loss_and_grad
from .tune_loss import loss_and_grad_jit as loss_and_grad_jit
from .tune_loss import pack_gains as pack_gains
from .tune_loss import parameter_names as parameter_names
from .tune_loss import prepare_batch as prepare_batch
from .tune_loss import richardson_differences as richardson_differences
from .tune_loss import trajectory_loss_terms as trajectory_loss_terms
from .tune_loss import trusted as trusted
from .tune_loss import unpack_gains as unpack_gains

MAX_LOG_STEP = math.log(np.finfo(np.float64).max)
"""The largest log gain float64 holds (about 709.8): a step in θ = log(gains) of this size or more
overflows a gain to inf (or underflows it to 0) from any starting gain near 1."""


def check_learning_rate(learning_rate, name: str = "adam") -> float:
    """``learning_rate`` as a float: a finite number > 0 and, for ``adam``/``adamw``, < :data:`MAX_LOG_STEP`.

    Raises:
        ValueError: one line saying why.
    """
    ok = not isinstance(learning_rate, bool) and isinstance(learning_rate, int | float | np.integer | np.floating)
    if not ok or not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate must be a finite number > 0, got {learning_rate!r}")
    if name in ("adam", "adamw") and learning_rate >= MAX_LOG_STEP:
        raise ValueError(
            f"learning_rate must be < {MAX_LOG_STEP:.1f} for {name}, got {learning_rate:g}: each step moves every "
            "log gain by about the learning rate, and a gain of exp(709.8) or more overflows float64"
        )
    return float(learning_rate)


def make_optimizer(
    name: str = "adam", *, learning_rate: float = 0.1, schedule: str = "constant", steps: int = 30, clip=None
):
    """An optax optimiser for θ = log(gains).

    Args:
        name: ``adam``, ``sgd`` or ``adamw`` (optax names; adamw's default weight decay 1e-4
            acts on the log gains, i.e. pulls every gain towards 1).
        learning_rate: peak step in log-gain units (0.1 ≈ 10 % change per step).
        schedule: ``constant``, ``cosine`` (decay to 0 over ``steps``) or ``exponential``
            (×0.1 over ``steps``).
        clip: clip the global gradient norm to this value first (None: no clipping).

    Raises:
        ValueError: a learning rate that is not a finite number > 0 or, for ``adam``/``adamw``
            (whose first step moves each log gain by about the learning rate), one of
            :data:`MAX_LOG_STEP` or more, which overflows the gains in one step.
    """
    check_learning_rate(learning_rate, name)
    if schedule == "constant":
        lr = learning_rate
    elif schedule == "cosine":
        lr = optax.cosine_decay_schedule(learning_rate, max(steps, 1))
    elif schedule == "exponential":
        lr = optax.exponential_decay(learning_rate, max(steps, 1), 0.1)
    else:
        raise ValueError(f"schedule must be constant, cosine or exponential, got {schedule!r}")
    makers = {"adam": optax.adam, "sgd": optax.sgd, "adamw": optax.adamw}
    if name not in makers:
        raise ValueError(f"optimizer must be one of {sorted(makers)}, got {name!r}")
    opt = makers[name](lr)
    return optax.chain(optax.clip_by_global_norm(clip), opt) if clip else opt


class TuneResult(NamedTuple):
    """Outcome of :func:`tune`.

    Attributes:
        initial_params, best_params, final_params: :class:`~lbcs_jax.Params` at the start,
            at the best held-out step and after the last step.
        best_step: step index of ``best_params``.
        history: one dict per evaluated step (see :func:`tune`).
        stopped: why the loop ended: ``steps``, ``early_stopping``,
            ``no_trusted_training_sample`` or ``non_finite_gradient`` (the last two: no update
            was possible, the next step would have repeated this one).
        wall_time_s: total wall time, s, summed over resumed runs (each counted up to its
            last checkpointed row).
        groups: the tuned groups.
    """

    initial_params: Params
    best_params: Params
    final_params: Params
    best_step: int
    history: list
    stopped: str
    wall_time_s: float
    groups: tuple

    def __repr__(self) -> str:
        # Short: why it stopped, the best step and its held-out loss, not three Params and the history.
        try:
            val = next((r["val"] for r in self.history if r.get("step") == self.best_step), {})
            loss = val.get("loss")
            best = f"val loss {loss:.4g}" if loss is not None else "val loss n/a"
            best += f" ({val['n_masked']} masked)" if "n_masked" in val else ""
            return (
                f"TuneResult({self.stopped} after {len(self.history)} evaluated steps, "
                f"best step {self.best_step}: {best}; groups {', '.join(self.groups)}; {float(self.wall_time_s):.1f} s)"
            )
        except Exception:  # placeholder fields (tree_map): no values to show
            return f"TuneResult(stopped={self.stopped!r})"

    def gains(self, which: str = "best") -> dict:
        """The tuned groups of ``initial``, ``best`` or ``final`` params as lists."""
        p = {"initial": self.initial_params, "best": self.best_params, "final": self.final_params}[which]
        return {g: np.asarray(getattr(p.gains, g)).tolist() for g in self.groups}


def _fingerprint(params, train, val, meta) -> str:
    # Identifies a tuning problem for resuming (the optimiser object itself is not hashed).
    h = hashlib.sha256(repr(meta).encode())
    for leaf in jax.tree_util.tree_leaves((params, train, val)):
        h.update(np.asarray(leaf).tobytes())
    return h.hexdigest()[:16]


def _val_loss(row) -> float:
    v = row["val"]["loss"]
    return math.inf if v is None else v


def _better(a: dict, b: dict | None, min_delta: float = 0.0) -> bool:
    # Fewer masked held-out samples first (a gain set that makes hard starts fail must not
    # win by dropping them from the mean), then a held-out loss lower by more than min_delta.
    if b is None:
        return True
    if a["val"]["n_masked"] != b["val"]["n_masked"]:
        return a["val"]["n_masked"] < b["val"]["n_masked"]
    return _val_loss(a) < _val_loss(b) - min_delta


def tune(
    params: Params,
    train_x0s,
    val_x0s,
    t1: float,
    *,
    groups=("delta",),
    settings: Settings = TUNE_SETTINGS,
    weights: LossWeights = DEFAULT_WEIGHTS,
    optimizer=None,
    steps: int = 30,
    patience: int = 10,
    min_delta: float = 0.0,
    gradient: str = "forward",
    checkpoint_dir=None,
    checkpoint_every: int = 5,
    progress: bool = True,
    callback=None,
    train_ref=None,
    val_ref=None,
    problem_id: str = "",
) -> TuneResult:
    """Tune the log gains of ``groups`` by gradient descent on the masked batch loss.

    Each step evaluates, at the current gains θ_k: the training loss and its gradient
    (:func:`loss_and_grad`) and the held-out metrics (:func:`evaluate`); then applies one
    optimiser update. The run stops after row ``steps`` (``steps`` updates give
    ``steps + 1`` rows), when the best row is ``patience`` rows old, or at once when no
    training sample is trusted or the gradient is not finite.

    Args:
        params: starting parameters (the tuned groups start at their values here).
        train_x0s, val_x0s: training and held-out initial states, (n, 12) and (m, 12).
        t1: horizon T, s.
        groups: gain groups to tune, from :data:`TUNABLE_GROUPS`.
        settings: numerics (:data:`TUNE_SETTINGS`); ``adjoint`` is set from ``gradient``.
        weights: :class:`LossWeights`.
        optimizer: an optax ``GradientTransformation``; default ``make_optimizer()``
            (Adam, learning rate 0.1 in log-gain units).
        steps: maximum number of updates.
        patience: stop early when the best held-out row is this many steps old.
        min_delta: a held-out loss must improve by more than this to count.
        gradient: ``forward`` or ``reverse`` (see :func:`loss_and_grad`).
        checkpoint_dir: if given, write ``checkpoint.npz`` (gains, optimiser state and
            history in one file, replaced atomically; ``history.json`` beside it is a readable
            copy) every ``checkpoint_every`` steps and at the end, and resume from it when it
            matches this problem (another problem raises ``ValueError``). A finished run is
            returned as it is, except that one which used up its steps continues when asked
            for more. The folder is claimed for this run (:class:`~lbcs_jax.store.FolderLock`).
        progress: show a tqdm bar with the losses.
        callback: called as ``callback(row)`` after each history row.
        train_ref, val_ref: reference trajectories (n, n_save, 12) for the ``reference``
            loss term (natural coordinates on the settings' grid), or None.
        problem_id: text that identifies what the checkpoint cannot see (the optimiser's
            settings; ``lbcs tune`` passes its ``[optimizer]`` table): a checkpoint written
            with another ``problem_id`` is refused.

    Returns:
        :class:`TuneResult`. Each history row has ``step``, ``theta`` (the log gains, list),
        ``gains`` (dict of lists), ``train`` (loss, n_trusted, n_masked, counts), ``grad``
        (list; None for non-finite entries), ``grad_norm``, ``val`` (:func:`evaluate`
        without per-sample arrays), ``wall_s`` (since the start, summed over resumes); the
        last row also has ``stopped``.

    The best row is the one with the fewest masked held-out samples, then the lowest held-out
    loss (improvement > ``min_delta``).

    Raises:
        ValueError: invalid inputs, a checkpoint of another problem, a checkpoint folder in use by
            another run (:class:`~lbcs_jax.store.StoredFileError`), or an update that took a gain
            out of float64's range (exp(θ) inf or 0: the learning rate is too large).
    """
    t_start = time.perf_counter()
    train, val, groups = _check_tune_inputs(
        params, train_x0s, val_x0s, t1, settings, groups, steps, patience, checkpoint_every, gradient
    )
    optimizer = optimizer if optimizer is not None else make_optimizer()
    t1 = float(t1)
    meta = (t1, groups, settings, weights, gradient, min_delta, patience, problem_id)
    job = _TuneJob(
        params=params,
        train=train,
        val=val,
        t1=t1,
        settings=settings,
        weights=weights,
        groups=groups,
        gradient=gradient,
        train_ref=train_ref,
        val_ref=val_ref,
        steps=steps,
        patience=patience,
        min_delta=min_delta,
        ckpt=Path(checkpoint_dir) if checkpoint_dir is not None else None,
        checkpoint_every=checkpoint_every,
        fingerprint=_fingerprint((params, train_ref, val_ref), train, val, meta),
    )
    return _tune_claimed(job, optimizer, t_start, progress, callback)


def _tune_claimed(job: "_TuneJob", optimizer, t_start: float, progress, callback) -> TuneResult:
    """:func:`_tune_in`, in the checkpoint folder claimed for this run when there is one."""
    if job.ckpt is None:
        return _tune_in(job, optimizer, t_start, progress, callback)
    if job.ckpt.exists() and not job.ckpt.is_dir():
        raise NotADirectoryError(f"cannot keep the tuning checkpoint in {job.ckpt}: it exists and is not a folder")
    job.ckpt.mkdir(parents=True, exist_ok=True)
    with FolderLock(job.ckpt):  # one run per checkpoint folder, as sweep claims its chunks folder
        return _tune_in(job, optimizer, t_start, progress, callback)


def _tune_in(job: "_TuneJob", optimizer, t_start: float, progress, callback) -> TuneResult:
    """The body of :func:`tune` once its inputs are checked (and its checkpoint folder claimed)."""
    theta, opt_state, history = _start_or_resume(job, optimizer)
    if history:  # wall time accumulates across resumes (up to the last checkpointed row)
        t_start -= history[-1]["wall_s"]
    stopped = _resumed_stop(history, job.steps)
    if stopped is None:
        stopped = _run_steps(job, optimizer, theta, opt_state, history, t_start, progress, callback)
    return _tune_result(job, history, stopped, t_start)


class _TuneJob(NamedTuple):
    """What stays fixed over one call of :func:`tune`: the checked problem and the loop's controls."""

    params: Params
    train: jax.Array
    val: jax.Array
    t1: float
    settings: Settings
    weights: LossWeights
    groups: tuple
    gradient: str
    train_ref: object
    val_ref: object
    steps: int
    patience: int
    min_delta: float
    ckpt: Path | None
    checkpoint_every: int
    fingerprint: str


def _check_tune_inputs(params, train_x0s, val_x0s, t1, settings, groups, steps, patience, checkpoint_every, gradient):
    """Check :func:`tune`'s arguments (``ValueError`` naming the first bad one).

    Returns:
        ``(train, val, groups)``: the training and held-out initial states as float64 (n, 12)
        arrays and the checked groups.
    """
    train, groups = prepare_batch(params, train_x0s, t1, settings, groups)
    val, _ = prepare_batch(params, val_x0s, t1, settings, groups)
    if not (isinstance(steps, int) and steps >= 0):
        raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
    if not (isinstance(patience, int) and patience >= 1) or not (
        isinstance(checkpoint_every, int) and checkpoint_every >= 1
    ):
        raise ValueError("patience and checkpoint_every must be integers >= 1")
    if gradient not in ("forward", "reverse"):
        raise ValueError(f"gradient must be 'forward' or 'reverse', got {gradient!r}")
    return train, val, groups


def _start_or_resume(job: _TuneJob, optimizer):
    """θ, optimiser state and history to start from.

    Returns:
        ``(theta, opt_state, history)``: the log gains of ``job.params`` with a fresh optimiser
        state and an empty history, or what ``job.ckpt/checkpoint.npz`` holds when it exists
        (:func:`_load_checkpoint`; a checkpoint of another problem raises ``ValueError``).
    """
    theta = pack_gains(job.params, groups=job.groups)
    opt_state = optimizer.init(theta)
    if job.ckpt is not None and (job.ckpt / "checkpoint.npz").exists():
        return _load_checkpoint(job.ckpt, job.fingerprint, opt_state)
    return theta, opt_state, []


def _resumed_stop(history: list, steps: int) -> str | None:
    """Why a resumed run has already ended, or None when it goes on (also for a new run).

    A run that stopped after using up its steps goes on when ``steps`` asks for more: its last
    row's ``stopped`` is removed (in place).
    """
    stopped = history[-1].get("stopped") if history else None
    if stopped == "steps" and steps > history[-1]["step"]:
        history[-1].pop("stopped")  # a run that used up its steps continues when asked for more
        stopped = None
    return stopped


def _evaluate_step(job: _TuneJob, k: int, theta, t_start: float):
    """Evaluate step ``k`` at θ: the training loss and its gradient, and the held-out metrics.

    Returns:
        ``(row, g, n_trusted, finite)``: the history row (see :func:`tune`), the gradient as a
        NumPy array, the number of trusted training samples and whether every gradient entry
        is finite.
    """
    r, g = loss_and_grad_jit(
        theta,
        job.train,
        job.params,
        job.t1,
        settings=job.settings,
        weights=job.weights,
        groups=job.groups,
        gradient=job.gradient,
        ref_xs=job.train_ref,
    )
    tr = batch_summary(r)
    rv = eval_batch(theta, job.val, job.params, job.t1, job.settings, job.weights, job.groups, ref_xs=job.val_ref)
    vs = batch_summary(rv)
    vs.pop("samples")
    g = np.asarray(g)
    finite = bool(np.all(np.isfinite(g)))
    row = {
        "step": k,
        "theta": [float(v) for v in np.asarray(theta)],
        "gains": _gains_dict(theta, job.params, job.groups),
        "train": {key: tr[key] for key in ("loss", "n_trusted", "n_masked", "counts")},
        "grad": [float(v) if np.isfinite(v) else None for v in g],
        "grad_norm": float(np.linalg.norm(g)) if finite else None,
        "val": vs,
        "wall_s": time.perf_counter() - t_start,
    }
    return row, g, tr["n_trusted"], finite


def _stop_reason(k: int, n_trusted: int, finite: bool, best_step: int, job: _TuneJob) -> str | None:
    """Why the run ends after row ``k``, or None when it goes on.

    Without a usable gradient (no trusted training sample, a non-finite entry) the next step
    would repeat this one; otherwise it ends when the best row is ``job.patience`` rows old or
    after row ``job.steps``.
    """
    if n_trusted == 0:
        return "no_trusted_training_sample"
    if not finite:
        return "non_finite_gradient"
    if k - best_step >= job.patience:
        return "early_stopping"
    if k == job.steps:
        return "steps"
    return None


def _run_steps(job: _TuneJob, optimizer, theta, opt_state, history: list, t_start, progress, callback) -> str | None:
    """Evaluate and update from the row after ``history``'s last up to ``job.steps``.

    Appends each row to ``history`` (in place), updates θ after every row with a usable
    gradient (also after the last, so that a checkpointed run can be continued) and writes the
    checkpoint every ``job.checkpoint_every`` steps and at the end.

    Returns:
        Why the loop ended (:func:`_stop_reason`), or None when there was no step left to run.
    """
    k0 = history[-1]["step"] + 1 if history else 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=job.steps + 1, initial=min(k0, job.steps + 1), desc="tune", unit="step")
    stopped = None
    for k in range(k0, job.steps + 1):
        row, g, n_trusted, finite = _evaluate_step(job, k, theta, t_start)
        history.append(row)
        best = _best_row(history, job.min_delta)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                train=row["train"]["loss"],
                val=row["val"]["loss"],
                masked=row["train"]["n_masked"] + row["val"]["n_masked"],
            )
        if callback is not None:
            callback(row)
        stopped = _stop_reason(k, n_trusted, finite, best["step"], job)
        if n_trusted > 0 and finite:
            updates, opt_state = optimizer.update(jnp.asarray(g), opt_state, theta)
            theta = optax.apply_updates(theta, updates)
            _check_gains(theta, job.groups, k)
        if stopped is not None:
            row["stopped"] = stopped
        if job.ckpt is not None and (stopped is not None or (k + 1) % job.checkpoint_every == 0):
            _save_checkpoint(job.ckpt, job.fingerprint, theta, opt_state, history)
        if stopped is not None:
            break
    if bar is not None:
        bar.close()
    return stopped


def _check_gains(theta, groups, k: int) -> None:
    """Refuse an update that took a gain out of float64's positive range (exp(θ) inf or 0): stop the
    run in one line instead of going on with, and writing, gains of inf or 0."""
    th = np.asarray(theta)
    with np.errstate(over="ignore"):
        gains = np.exp(np.where(np.isfinite(th), th, np.inf))
    bad = ~(np.isfinite(gains) & (gains > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"step {k}'s update took {parameter_names(groups)[i]} to exp({th[i]:.6g}), out of float64's range: "
            "the learning rate is too large for this problem; lower it (optimizer.learning_rate)"
        )


def _tune_result(job: _TuneJob, history: list, stopped: str | None, t_start: float) -> TuneResult:
    """The :class:`TuneResult` of a finished loop (``ValueError`` when no row was evaluated)."""
    if not history:
        raise ValueError("no step was evaluated (steps < the checkpoint's last step?)")
    best = _best_row(history, job.min_delta)
    return TuneResult(
        initial_params=job.params,
        best_params=unpack_gains(jnp.asarray(best["theta"]), job.params, groups=job.groups),
        final_params=unpack_gains(jnp.asarray(history[-1]["theta"]), job.params, groups=job.groups),
        best_step=best["step"],
        history=history,
        stopped=stopped or "steps",
        wall_time_s=time.perf_counter() - t_start,
        groups=job.groups,
    )


def _gains_dict(theta, params, groups) -> dict:
    p = unpack_gains(theta, params, groups=groups)
    return {g: np.asarray(getattr(p.gains, g)).tolist() for g in groups}


def _best_row(history, min_delta=0.0):
    best = None
    for row in history:
        if _better(row, best, min_delta):
            best = row
    return best


def _save_checkpoint(d: Path, fp, theta, opt_state, history):
    # One file, replaced atomically: gains, optimiser state and history always belong together.
    d.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(opt_state)
    atomic_savez(
        d / "checkpoint.npz",
        fingerprint=fp,
        theta=np.asarray(theta),
        history=np.asarray(json.dumps(history)),
        **{f"opt_{i}": np.asarray(v) for i, v in enumerate(leaves)},
    )
    atomic_write_text(d / "history.json", json.dumps(history, indent=1))  # for reading; resume uses the npz


def _load_checkpoint(d: Path, fp, opt_state_template):
    path = d / "checkpoint.npz"
    leaves, treedef = jax.tree_util.tree_flatten(opt_state_template)
    try:
        z = load_npz(path, fields=("fingerprint", "theta", "history"))
    except StoredFileError as exc:
        raise ValueError(f"{exc}; delete it to start this tuning run over") from None
    n_opt = sum(1 for k in z if k.startswith("opt_"))
    if str(z["fingerprint"]) != fp or n_opt != len(leaves):
        raise ValueError(f"{d} holds a checkpoint of a different tuning problem; use another directory")
    try:
        history = json.loads(str(z["history"]))
        restored = [jnp.asarray(z[f"opt_{i}"], dtype=jnp.asarray(v).dtype) for i, v in enumerate(leaves)]
        if not (isinstance(history, list) and z["theta"].ndim == 1 and np.all(np.isfinite(z["theta"]))):
            raise ValueError("its history or gains are malformed")
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{path} is damaged ({exc}); delete it to start this tuning run over") from None
    return jnp.asarray(z["theta"]), jax.tree_util.tree_unflatten(treedef, restored), history
