"""The tuning objective of the LbCS gains (δ, optionally ξ and γ) through diffrax, and its gradient.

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
:func:`lbcs_jax.tune.tune` then stops with ``non_finite_gradient``. ``benchmarks/tune_gradients.py`` measures
both modes (time per gradient, peak memory).

Gradients are only meaningful where the loss is smooth. With the paper's Table 1 δ1, δ2 the
lateral loop chatters at its velocity bounds and the loss is rough on the scale of any
usable finite-difference step (docs/studies/tuning.md); :func:`check_gradient` reports that.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._precision import require_x64
from .formulation import FORMULATIONS
from .params import Params, validate_params, validate_state
from .questions import RESOLVED, roa_summary
from .simulate import MAX_STEPS, OUTCOMES, Settings, simulate_batchable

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
loss_and_grad_jit = jax.jit(loss_and_grad, static_argnames=_STATIC)
"""Compiled :func:`loss_and_grad` (``settings``, ``groups``, ``gradient`` static): what :func:`lbcs_jax.tune.tune`
steps with."""
batch_loss_jit = jax.jit(batch_loss, static_argnames=("settings", "groups", "reach_tol"))
"""Compiled :func:`batch_loss` (forward only; :func:`eval_batch` calls it)."""


def eval_batch(theta, x0s, params, t1, settings, weights, groups, reach_tol=0.05, ref_xs=None):
    """The compiled :func:`batch_loss` at ``theta`` (forward only): one call signature for every evaluation
    (:func:`evaluate`, the validation batch of :func:`lbcs_jax.tune.tune`), so they share one compilation."""
    return batch_loss_jit(
        theta, x0s, params, t1, settings=settings, weights=weights, groups=groups, reach_tol=reach_tol, ref_xs=ref_xs
    )


def prepare_batch(params, x0s, t1, settings, groups):
    """Check a batch's inputs (one-line ``ValueError``) and return them as the compiled functions take them."""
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
    x0s, groups = prepare_batch(params, x0s, t1, settings, ("delta",))
    theta = pack_gains(params, groups=groups)
    r = eval_batch(theta, x0s, params, float(t1), settings, weights, groups, reach_tol)
    return batch_summary(r)


def batch_summary(r: BatchLoss) -> dict:
    """A :class:`BatchLoss` as a JSON-able dict: the loss and its terms, the label counts and the attracted
    fraction with its Wilson interval (as for sweeps)."""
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


def richardson_differences(loss_at, theta, step: float, base_mask):
    """Central differences of a loss in each entry of θ with steps ``step`` and ``step/10``, and their
    Richardson extrapolation (100·fd_small − fd)/99 (error O(step⁴)): the finite-difference side of
    :func:`check_gradient` and :func:`lbcs_jax.robust_objective.check_robust_gradient`.

    Args:
        loss_at: ``loss_at(theta) -> (loss (float), mask (array))``; the mask is what must not change under
            the steps (the trusted samples, the violated runs).
        theta: the point (k,); step: the larger step, > 0; base_mask: the mask at ``theta``.

    Returns:
        ``(fd, fd_small, fd_richardson, changed)``: three (k,) arrays and whether any perturbed evaluation's
        mask differed from ``base_mask``.
    """
    changed = False

    def fd(h):
        nonlocal changed
        out = np.zeros(theta.shape[0])
        for i in range(theta.shape[0]):
            vals = []
            for sgn in (1.0, -1.0):
                loss, mask = loss_at(theta.at[i].add(sgn * h))
                changed |= bool(np.any(mask != base_mask))
                vals.append(loss)
            out[i] = (vals[0] - vals[1]) / (2 * h)
        return out

    f1, f2 = fd(step), fd(step / 10)
    return f1, f2, (100.0 * f2 - f1) / 99.0, changed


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
    x0s, groups = prepare_batch(params, x0s, t1, settings, groups)
    theta = pack_gains(params, groups=groups)
    r, g = loss_and_grad_jit(
        theta, x0s, params, float(t1), settings=settings, weights=weights, groups=groups, gradient=gradient
    )

    def loss_at(th):
        ri = eval_batch(th, x0s, params, float(t1), settings, weights, groups)
        return float(ri.loss), np.asarray(ri.trusted)

    f1, f2, fr, changed = richardson_differences(loss_at, theta, step, np.asarray(r.trusted))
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
