"""Gradient-based tuning of the LbCS gains (δ, optionally ξ and γ) with optax, through diffrax.

The tuned parameters are the logarithms of the chosen gain groups (so the gains stay
positive and a step is a relative change). The loss is averaged over a batch of initial
states (``vmap``); each trajectory contributes (:func:`trajectory_loss_terms`)

* ``position``: (1/T) ∫ |x − τ|² dt, m² — reach the target quickly;
* ``tilt``: (1/T) ∫ (φ² + θ²) dt, rad² — stay near-horizontal (the paper's fragile payload);
* ``margin``: soft maximum over the saved times and the nine constraints of
  −log(S_s/S_s,max) and −log(D_d/D_d,max) (0 at rest and level, → ∞ at a bound);
* ``effort``: (1/T) ∫ |closed-loop accelerations (23)–(28)|² dt (m²/s⁴ and rad²/s⁴ summed);
* ``reference``: (1/T) ∫ |(x, y, z, φ, θ, ψ) − reference|² dt against given reference
  trajectories (off unless references are passed; used to check that tuning recovers
  known gains).

With ``LossWeights(to_entry=1)`` every term is taken only up to the first saved time within the
target sphere r_τ (the paper's t_τ), the position integrand becomes |x − τ|² − r_τ² (zero at the
entry, so the position term does not jump when the entry moves by a grid step; the tilt, effort and
margin terms do, by one cell's worth, which finite differences see and autodiff does not), and a
``max_steps`` sample that entered the sphere before it stalled is trusted: its reached part is. This is the objective
that the paper's own gains can be tuned with (docs/certificates.md, docs/studies/tuning.md): with
Table 1's δ every lateral start stalls *after* it arrives.

The integrals are trapezoid sums over the solver's saved grid (``Settings.n_save``), over the cells
whose both ends were reached (and lie in the window).

Untrustworthy samples (any label but ``converged``/``not_converged``) are masked: they add
nothing to the loss or its gradient, they are counted in every report, and a step whose
training batch has no trusted sample ends the run (so does a non-finite gradient). Gradients are taken in forward mode
(``jax.jacfwd`` with diffrax ``ForwardMode``) by default: a handful of parameters (6 for δ,
at most 15), memory independent of the number of solver steps, no checkpoint
recomputation, and a masked sample's (possibly non-finite) tangents are dropped by a
``select`` instead of being multiplied by zero. ``gradient="reverse"`` (diffrax
``RecursiveCheckpointAdjoint``) is available for comparison, but on this closed loop it
returns NaN even when every sample is trusted (measured with diffrax 0.7.2; the vector
field's own VJP at states along the trajectory is finite, the cause is not identified — a
plausible one is 0·∞ at trial states of rejected steps, which forward mode discards);
:func:`tune` then stops with ``non_finite_gradient``. ``benchmarks/tune_gradients.py`` measures
both modes (time per gradient, peak memory).

Gradients are only meaningful where the loss is smooth. With the paper's Table 1 δ1, δ2 the
lateral loop chatters at its velocity bounds and the loss is rough on the scale of any
usable finite-difference step (docs/studies/tuning.md); :func:`check_gradient` reports that.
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

from ._precision import require_x64
from .formulation import FORMULATIONS
from .params import Params, validate_params, validate_state
from .questions import RESOLVED, roa_summary
from .simulate import MAX_STEPS, OUTCOMES, Settings, simulate_batchable
from .store import FolderLock, StoredFileError, atomic_savez, atomic_write_text, load_npz

TUNABLE_GROUPS = ("xi", "gamma", "delta")
"""Gain groups :func:`tune` can tune (each with all its entries)."""

TERMS = ("position", "tilt", "margin", "effort", "reference")
"""Names of the loss terms, in the order of :func:`trajectory_loss_terms`."""

TUNE_SETTINGS = Settings(solver="tsit5", rtol=1e-8, atol=1e-10, max_steps=20_000, n_save=151, adjoint="forward")
"""Default numerics for tuning: Tsit5 (no Newton solves to differentiate; the stiff δ3 mode
costs ~1 step per ms), tolerances at which the losses of neighbouring gains are resolved,
and a step cap that bounds the cost of a sample that chatters (it is then masked)."""


class LossWeights(NamedTuple):
    """Weights of the loss terms (see the module docstring for each term and its unit).

    Attributes:
        position: weight of (1/T) ∫ |e|² dt, 1/m².
        tilt: weight of (1/T) ∫ (φ² + θ²) dt, 1/rad².
        margin: weight of the soft-max constraint-margin barrier (dimensionless).
        effort: weight of (1/T) ∫ |accelerations|² dt (0: off).
        reference: weight of the reference-tracking term (needs references).
        sharpness: β of the soft maximum ``(1/β) log mean exp(β·b)`` over the margin
            barriers b; large β → the maximum, small β → the mean.
        to_entry: a switch, 0 or 1 (traced, so switching does not recompile): 1 takes every
            term up to the first entry into the target sphere only (module docstring).
    """

    position: float = 1.0
    tilt: float = 1.0
    margin: float = 1e-3
    effort: float = 0.0
    sharpness: float = 10.0
    reference: float = 0.0
    to_entry: float = 0.0


DEFAULT_WEIGHTS = LossWeights()


def _check_groups(groups) -> tuple:
    groups = tuple(groups)
    bad = [g for g in groups if g not in TUNABLE_GROUPS]
    if bad or not groups or len(set(groups)) != len(groups):
        raise ValueError(f"groups must be distinct names from {TUNABLE_GROUPS}, got {groups}")
    return groups


def pack_gains(params: Params, *, groups=("delta",)) -> jax.Array:
    """log of the chosen gain groups, concatenated: the vector θ that :func:`tune` moves."""
    groups = _check_groups(groups)
    return jnp.concatenate([jnp.log(getattr(params.gains, g)) for g in groups])


def unpack_gains(theta: jax.Array, params: Params, *, groups=("delta",)) -> Params:
    """Inverse of :func:`pack_gains`: ``params`` with the groups set to exp(θ) (jit-able)."""
    groups = _check_groups(groups)
    new, i = {}, 0
    for g in groups:
        k = getattr(params.gains, g).shape[0]
        new[g] = jnp.exp(theta[i : i + k])
        i += k
    return params._replace(gains=params.gains._replace(**new))


def parameter_names(groups=("delta",)) -> list[str]:
    """Names of the entries of θ, e.g. ``['delta[0]', ..., 'delta[5]']``."""
    sizes = {"xi": 3, "gamma": 6, "delta": 6}
    return [f"{g}[{i}]" for g in _check_groups(groups) for i in range(sizes[g])]


def trusted(outcome) -> jax.Array:
    """Whether an outcome can be used: ``converged`` or ``not_converged`` (reached t1 inside
    D(L) with L non-increasing)."""
    return jnp.isin(outcome, jnp.asarray(RESOLVED))


def trajectory_loss_terms(
    traj, params: Params, t1, settings: Settings, *, sharpness: float = 10.0, ref_xs=None, window=None, floor2=0.0
) -> jax.Array:
    """The loss terms (:data:`TERMS`) of one trajectory from ``t0 = 0`` to ``t1``.

    Args:
        traj: :class:`~lbcs_jax.Trajectory` from :func:`~lbcs_jax.simulate_batchable`.
        params: the parameters it was run with.
        t1: horizon T, s.
        settings: the settings it was run with (formulation and grid).
        sharpness: β of the margin soft maximum.
        ref_xs: reference states on the same grid (n_save, 12), or None (term = 0).
        window: saved times to include (n_save,) bool, or None (all reached ones).
        floor2: subtracted from |e|² in the position integrand (m²; r_τ² up to the entry).

    Returns:
        (5,) array; entries are finite for a trusted trajectory with a saved time in ``window``
        (an empty window makes the margin term −inf; :func:`batch_loss` masks such a sample).
        Unreached saved entries (an early stop) are zeroed, so an untrusted trajectory's terms are
        finite but meaningless — mask them with :func:`trusted`.
    """
    form = FORMULATIONS[settings.formulation]
    ok = traj.valid if window is None else traj.valid & window
    # Safe values where the solve did not reach: keeps the arithmetic (and its tangents) finite.
    x_safe = jnp.zeros(12).at[:3].set(params.target.tau)
    ys = jnp.where(ok[:, None], traj.ys, form.to_internal(x_safe, params))
    xs = jnp.where(ok[:, None], traj.xs, x_safe)  # traj.xs is from_internal(traj.ys) where reached
    dt = t1 / (settings.n_save - 1)
    e = jax.vmap(form.position_error, (0, None))(ys, params)
    pos = jnp.where(ok, jnp.maximum(jnp.sum(e * e, axis=-1) - floor2, 0.0), 0.0)
    tilt = jnp.where(ok, xs[:, 3] ** 2 + xs[:, 4] ** 2, 0.0)
    acc = jax.vmap(form.accelerations, (0, None))(ys, params)
    eff = jnp.where(ok, jnp.sum(acc * acc, axis=-1), 0.0)

    lim = params.limits
    full = jnp.concatenate([0.5 * lim.angle_max**2, 0.5 * lim.vel_max**2])
    m = jax.vmap(form.margins, (0, None))(ys, params) / full
    b = jnp.where(ok[:, None], -jnp.log(jnp.clip(m, 1e-300, None)), 0.0)
    n_b = jnp.maximum(jnp.sum(ok), 1) * b.shape[1]
    soft = (jax.scipy.special.logsumexp(jnp.where(ok[:, None], sharpness * b, -jnp.inf)) - jnp.log(n_b)) / sharpness

    if ref_xs is None:
        ref = jnp.zeros_like(pos)
    else:
        d = xs[:, :6] - ref_xs[:, :6]
        ref = jnp.where(ok, jnp.sum(d * d, axis=-1), 0.0)
    T = jnp.asarray(t1)
    seg = ok[:-1] & ok[1:]  # trapezoid cells with both ends inside the window (no half cell past its edge)

    def integral(f):
        return jnp.sum(jnp.where(seg, 0.5 * (f[:-1] + f[1:]), 0.0)) * dt / T

    return jnp.stack([integral(pos), integral(tilt), soft, integral(eff), integral(ref)])


def _weights_vector(w: LossWeights) -> jnp.ndarray:
    return jnp.stack([jnp.asarray(v, dtype=jnp.float64) for v in (w.position, w.tilt, w.margin, w.effort, w.reference)])


class BatchLoss(NamedTuple):
    """Per-sample details of one batch loss evaluation (arrays with a leading batch axis).

    Attributes:
        loss: masked mean of the per-sample losses (scalar).
        per_sample: weighted loss of each sample (n,); NaN where untrusted.
        terms: the terms (:data:`TERMS`) of each sample (n, 5); NaN where untrusted.
        outcome: outcome index of each sample (n,).
        trusted: (n,) bool.
        n_trusted: number of trusted samples (scalar int).
        reach_time: first saved time after which |e| ≤ ``reach_tol`` up to T (n,), s;
            NaN if never or untrusted.
        entry_time: first saved time with |e| ≤ r_τ (n,), s, the paper's t_τ; NaN if never or
            untrusted.
        max_tilt: max over the saved times of max(|φ|, |θ|) (n,), rad; NaN if untrusted.
        final_distance: |e| where the solve stopped (n,), m (T, or earlier for an early stop; not
            masked).
        num_steps: solver steps (n,).
    """

    loss: jax.Array
    per_sample: jax.Array
    terms: jax.Array
    outcome: jax.Array
    trusted: jax.Array
    n_trusted: jax.Array
    reach_time: jax.Array
    entry_time: jax.Array
    max_tilt: jax.Array
    final_distance: jax.Array
    num_steps: jax.Array


def batch_loss(
    theta: jax.Array,
    x0s: jax.Array,
    params: Params,
    t1,
    *,
    settings: Settings = TUNE_SETTINGS,
    weights: LossWeights = DEFAULT_WEIGHTS,
    groups=("delta",),
    reach_tol: float = 0.05,
    ref_xs=None,
) -> BatchLoss:
    """Masked mean loss over a batch of initial states at gains exp(θ) (pure, jit/vmap-able).

    Args:
        theta: log gains (k,), see :func:`pack_gains`.
        x0s: initial states (n, 12).
        params: base parameters (the groups in ``groups`` are replaced by exp(θ)).
        t1: horizon T, s.
        settings, groups: static; ``weights`` is traced (changing it does not recompile).
        reach_tol: radius for ``reach_time``, m.
        ref_xs: reference trajectories (n, n_save, 12) for the ``reference`` term, or None.

    Returns:
        :class:`BatchLoss`; ``loss`` is 0 when no sample is trusted.
    """
    p = unpack_gains(theta, params, groups=groups)
    wv = _weights_vector(weights)
    ts = jnp.linspace(0.0, t1, settings.n_save)

    def one(x0, ref):
        tr = simulate_batchable(x0, p, 0.0, t1, settings)
        form = FORMULATIONS[settings.formulation]
        dist = jnp.linalg.norm(jax.vmap(form.position_error, (0, None))(jnp.nan_to_num(tr.ys), p), axis=-1)
        inside = tr.valid & (dist <= p.target.radius)
        entered = jnp.any(inside)
        k_entry = jnp.where(entered, jnp.argmax(inside), ts.shape[0] - 1)
        windowed = weights.to_entry > 0.5
        window = jnp.where(windowed, jnp.arange(ts.shape[0]) <= k_entry, True)
        floor2 = jnp.where(windowed, p.target.radius**2, 0.0)
        terms = trajectory_loss_terms(
            tr, p, t1, settings, sharpness=weights.sharpness, ref_xs=ref, window=window, floor2=floor2
        )
        # A stall after the entry leaves the part up to the entry trusted.
        ok = trusted(tr.outcome) | (windowed & entered & (tr.outcome == MAX_STEPS))
        entry = jnp.where(ok & entered, ts[k_entry], jnp.nan)
        outside = (dist > reach_tol) | ~tr.valid
        last_out = jnp.max(jnp.where(outside, jnp.arange(ts.shape[0]), -1))
        reached = ok & (last_out < ts.shape[0] - 1)
        reach = jnp.where(reached, ts[jnp.minimum(last_out + 1, ts.shape[0] - 1)], jnp.nan)
        tilt = jnp.max(jnp.where(tr.valid[:, None], jnp.abs(jnp.nan_to_num(tr.xs[:, 3:5])), 0.0))
        return terms, ok, tr.outcome, reach, entry, jnp.where(ok, tilt, jnp.nan), tr.final_distance, tr.num_steps

    terms, ok, outcome, reach, entry, tilt, dist, steps = jax.vmap(one)(x0s, ref_xs)
    per = terms @ wv
    n_ok = jnp.sum(ok)
    loss = jnp.sum(jnp.where(ok, per, 0.0)) / jnp.maximum(n_ok, 1)
    nan = jnp.nan
    return BatchLoss(
        loss=loss,
        per_sample=jnp.where(ok, per, nan),
        terms=jnp.where(ok[:, None], terms, nan),
        outcome=outcome,
        trusted=ok,
        n_trusted=n_ok,
        reach_time=reach,
        entry_time=entry,
        max_tilt=tilt,
        final_distance=dist,
        num_steps=steps,
    )


def loss_and_grad(
    theta,
    x0s,
    params,
    t1,
    *,
    settings=TUNE_SETTINGS,
    weights=DEFAULT_WEIGHTS,
    groups=("delta",),
    gradient="forward",
    ref_xs=None,
):
    """:func:`batch_loss` and its gradient with respect to θ (pure; ``jit`` it with the
    static arguments, or use :func:`tune`).

    Args:
        gradient: ``"forward"`` (``jax.jacfwd``, diffrax ``ForwardMode``; the default) or
            ``"reverse"`` (``jax.grad``, diffrax ``RecursiveCheckpointAdjoint``).

    Returns:
        ``(BatchLoss, grad)``, grad of shape θ.shape.
    """
    if gradient not in ("forward", "reverse"):
        raise ValueError(f"gradient must be 'forward' or 'reverse', got {gradient!r}")
    s = settings._replace(adjoint="forward" if gradient == "forward" else "recursive")

    def f(th):
        r = batch_loss(th, x0s, params, t1, settings=s, weights=weights, groups=groups, ref_xs=ref_xs)
        return r.loss, r

    if gradient == "forward":
        g, r = jax.jacfwd(f, has_aux=True)(theta)
    else:
        (_, r), g = jax.value_and_grad(f, has_aux=True)(theta)
    return r, g


_STATIC = ("settings", "groups", "gradient")
_loss_and_grad_jit = jax.jit(loss_and_grad, static_argnames=_STATIC)
_batch_loss_jit = jax.jit(batch_loss, static_argnames=("settings", "groups", "reach_tol"))


def _eval_batch(theta, x0s, params, t1, settings, weights, groups, reach_tol=0.05, ref_xs=None):
    # One call signature for every forward-only evaluation, so they share one compilation.
    return _batch_loss_jit(
        theta, x0s, params, t1, settings=settings, weights=weights, groups=groups, reach_tol=reach_tol, ref_xs=ref_xs
    )


def _prepare(params, x0s, t1, settings, groups):
    require_x64()
    validate_params(params)
    x0s = jnp.asarray(x0s, dtype=jnp.float64)
    if x0s.ndim != 2 or x0s.shape[1] != 12:
        raise ValueError(f"initial states must have shape (n, 12), got {x0s.shape}")
    for x in np.asarray(x0s):
        validate_state(x, params)
    if not float(t1) > 0:
        raise ValueError(f"t1 must be > 0, got {t1}")
    if not isinstance(settings, Settings):
        raise ValueError(f"settings must be an lbcs_jax.Settings, got {type(settings).__name__}")
    return x0s, _check_groups(groups)


def evaluate(params: Params, x0s, t1, *, settings=TUNE_SETTINGS, weights=DEFAULT_WEIGHTS, reach_tol=0.05) -> dict:
    """Loss and held-out metrics of the gains in ``params`` over ``x0s`` (no gradient).

    Returns:
        dict with ``loss`` (masked mean), ``n``, ``n_trusted``, ``n_masked``, ``counts``
        (per label), ``attracted`` (converged) with ``attracted_fraction`` and its Wilson
        95 % ``attracted_ci`` over the samples labelled ``converged`` or ``not_converged`` (with
        ``to_entry`` a run that stalls after its entry is trusted but not counted there),
        ``reach_time_median`` (s, over the
        samples that reached ``reach_tol``; None if none), ``n_reached``,
        ``max_tilt_max``/``max_tilt_median`` (rad; includes the initial attitude),
        ``tilt_rms_median`` (median of sqrt((1/T)∫(φ²+θ²)dt), rad), ``terms`` (masked means) and the
        per-sample arrays under ``samples``.
    """
    x0s, groups = _prepare(params, x0s, t1, settings, ("delta",))
    theta = pack_gains(params, groups=groups)
    r = _eval_batch(theta, x0s, params, float(t1), settings, weights, groups, reach_tol)
    return _summary(r)


def _summary(r: BatchLoss) -> dict:
    roa = roa_summary(r)  # counts, attracted fraction and its Wilson interval, as for sweeps
    n, k = roa["n"], roa["n_attracted"]
    m = int(np.sum(np.asarray(r.trusted)))  # with to_entry, stalls after the entry count too
    reach = np.asarray(r.reach_time)
    entry = np.asarray(r.entry_time)
    tilt = np.asarray(r.max_tilt)
    terms = np.asarray(r.terms)

    def stat(f, a):
        a = a[np.isfinite(a)]
        return float(f(a)) if a.size else None

    return {
        "loss": float(r.loss) if m else None,
        "n": n,
        "n_trusted": m,
        "n_masked": n - m,
        "counts": {name: c for name, c in roa["counts"].items() if c},
        "attracted": k,
        "attracted_fraction": roa["roa_fraction"],
        "attracted_ci": [roa["ci_low"], roa["ci_high"]],
        "n_reached": int(np.isfinite(reach).sum()),
        "reach_time_median": stat(np.median, reach),
        "n_entered": int(np.isfinite(entry).sum()),
        "entry_time_median": stat(np.median, entry),
        "max_tilt_median": stat(np.median, tilt),
        "max_tilt_max": stat(np.max, tilt),
        "tilt_rms_median": stat(np.median, np.sqrt(terms[:, 1])),
        "terms": {t: stat(np.mean, terms[:, i]) for i, t in enumerate(TERMS)},
        "samples": {
            "loss": np.asarray(r.per_sample).tolist(),
            "outcome": [OUTCOMES[i] for i in np.asarray(r.outcome)],
            "reach_time": reach.tolist(),
            "entry_time": entry.tolist(),
            "max_tilt": tilt.tolist(),
            "num_steps": np.asarray(r.num_steps).tolist(),
        },
    }


def check_gradient(
    params: Params,
    x0s,
    t1,
    *,
    settings=TUNE_SETTINGS,
    weights=DEFAULT_WEIGHTS,
    groups=("delta",),
    step: float = 1e-3,
    gradient: str = "forward",
) -> dict:
    """Compare the autodiff gradient of the batch loss with central finite differences.

    Finite differences are taken in θ = log(gain) with steps ``step`` and ``step/10`` and
    combined by Richardson extrapolation (error O(step⁴)). If the two differ by much more
    than their truncation error the loss is not smooth at that scale (chatter, a step-count
    change, a masked sample appearing) and the autodiff number should not be trusted either.

    Returns:
        dict with ``names``, ``grad``, ``fd`` (step), ``fd_small`` (step/10),
        ``fd_richardson`` = (100·fd_small − fd)/99, ``rel_err`` = ‖grad − fd_richardson‖∞ /
        ‖fd_richardson‖∞, ``fd_consistency`` = ‖fd − fd_small‖∞ / ‖fd_richardson‖∞ (both None
        when no sample is trusted), the loss,
        ``n_trusted`` and ``n`` (samples), and ``trusted_changed`` (whether any
        perturbed evaluation masked a different set of samples).
    """
    if not step > 0:
        raise ValueError(f"step must be > 0, got {step}")
    x0s, groups = _prepare(params, x0s, t1, settings, groups)
    theta = pack_gains(params, groups=groups)
    r, g = _loss_and_grad_jit(
        theta, x0s, params, float(t1), settings=settings, weights=weights, groups=groups, gradient=gradient
    )
    base_ok = np.asarray(r.trusted)
    changed = False

    def fd(h):
        nonlocal changed
        out = np.zeros(theta.shape[0])
        for i in range(theta.shape[0]):
            vals = []
            for sgn in (1.0, -1.0):
                ri = _eval_batch(theta.at[i].add(sgn * h), x0s, params, float(t1), settings, weights, groups)
                changed |= bool(np.any(np.asarray(ri.trusted) != base_ok))
                vals.append(float(ri.loss))
            out[i] = (vals[0] - vals[1]) / (2 * h)
        return out

    f1, f2 = fd(step), fd(step / 10)
    fr = (100.0 * f2 - f1) / 99.0
    g = np.asarray(g)
    scale = max(np.max(np.abs(fr)), 1e-300)
    if int(r.n_trusted) == 0:  # nothing to differentiate: the loss is identically 0
        err = cons = None
    else:
        err = float(np.max(np.abs(g - fr)) / scale)
        cons = float(np.max(np.abs(f1 - f2)) / scale)
    return {
        "names": parameter_names(groups),
        "loss": float(r.loss),
        "grad": g.tolist(),
        "fd": f1.tolist(),
        "fd_small": f2.tolist(),
        "fd_richardson": fr.tolist(),
        "rel_err": err,
        "fd_consistency": cons,
        "n_trusted": int(r.n_trusted),
        "n": int(x0s.shape[0]),
        "trusted_changed": changed,
        "step": step,
    }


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
    train, groups = _prepare(params, train_x0s, t1, settings, groups)
    val, _ = _prepare(params, val_x0s, t1, settings, groups)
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
    r, g = _loss_and_grad_jit(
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
    tr = _summary(r)
    rv = _eval_batch(theta, job.val, job.params, job.t1, job.settings, job.weights, job.groups, ref_xs=job.val_ref)
    vs = _summary(rv)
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
