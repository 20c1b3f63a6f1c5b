"""The robust objective: the LbCS gains scored on the implemented loop, with its forward-mode gradient.

:mod:`lbcs_jax.tune` tunes on the paper's ideal loop. This module tunes on the loop as it would fly:
:func:`lbcs_jax.sampled.simulate_implemented_batchable` (eq. (30) sampled with zero-order hold, eq. (4)
and the rotor limits, model mismatch, wind, gusts, noise), over a batch of starts *and* a batch of
:class:`~lbcs_jax.Implementation` s (sampled mismatch factors and winds,
:func:`lbcs_jax.robust_tune.sample_implementations`),
every pair of them one run (two nested ``vmap`` s).

**The objective** (:func:`robust_loss`; derivation and choices in docs/certificates.md, "Tuning for
robustness"). Per run r, on the grid of every control period (each saved state is a sample state):

* μ_r: the smallest *normalised margin* m_i = 1 − (x_i/b_i)² over the sample states the run began a
  period from (and, for a run that kept D(L), its end) and the nine bounds b_i of D(L) (φmax, θmax,
  ψmax, vmax, wmax, umax, qmax, pmax, rmax; eqs. 11–19; m_i = S_i/S_i,max and D_i/D_i,max): 1 at rest
  and level, 0 on a bound.
* ``violation`` v_r = 1 − t_v/T for a run that crossed a bound at t_v (the crossing time interpolated
  within its substep, :class:`~lbcs_jax.sampled.ImplementedRun`), 0 otherwise: the share of the horizon
  lost to the violation.
* the **robust margin** s_r = μ_r for a run that kept D(L) and s_r = −v_r for one that left it: in
  [−1, 1], positive by the margin kept, negative by the horizon lost (an early crossing is worse).
* ``position`` p_r = (1/T) Σ_k |e_k|² Δt over the period starts, m², with the state frozen at the stop
  after a violation (a run cannot lower it by stopping early): reach the target.

A violated run's states from the stop on are not used for its margin: the state at the stop is outside
D(L) by one period's overshoot, which in the sampled loop is erratic (a command that divides by a small
thrust-direction factor, held for a period, can throw the state far out) and says nothing about how
early the run failed; −v_r does, is bounded, and its derivative −(dt_v/dθ)/T pushes the crossing later.

Over the batch, the worst case is a soft minimum μ_β = −(1/β) log mean_r exp(−β s_r) (min ≤ μ_β ≤ mean;
β = ``sharpness``), so that the gradient sees the few worst runs and not only the single worst one; the
loss is

    loss = −w_margin · μ_β + w_violation · mean_r v_r + w_position · mean_r p_r.

A violated run therefore gives a finite, bounded loss: its run stops (eq. (30) is undefined outside
D(L)), its robust margin is −v_r ∈ [−1, 0]. The loss jumps where a crossing appears or disappears (s_r
between ≈ 0 and −v_r; the event being penalised) and has a kink where the worst moment moves from one
sample state or bound to another; elsewhere it is smooth and its gradient is exact. Runs labelled
``nonfinite`` are masked (they add nothing, their tangents are dropped by a ``select``) and counted.

**The gradient** (:func:`robust_loss_and_grad`) is taken in forward mode (``jax.jacfwd``) over
θ = log(gains) (:func:`lbcs_jax.tune.pack_gains`): the implemented loop steps its periods in a
``lax.fori_loop`` with traced bounds, i.e. a ``lax.while_loop``, which forward mode differentiates and
reverse mode cannot; with 6 gains (δ) to 15 (ξ, γ, δ) forward mode costs 7–16 evaluations' worth of
tangents and memory independent of the number of periods, against a reverse pass that would have to
store every period of every run. The hard minimum over the sample states and bounds within a run has the
tangent of its minimiser (a kink where the worst moment moves from one sample or bound to another);
:func:`check_robust_gradient` compares it with central finite differences.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._precision import require_x64
from .implementation import Implementation
from .params import Params, validate_params, validate_state
from .sampled import (
    DEFAULT_METHOD,
    DEFAULT_SUBSTEPS,
    IMPLEMENTED_OUTCOMES,
    METHODS,
    NONFINITE,
    VIOLATED,
    is_noisy,
    simulate_implemented_batchable,
)
from .simulate import Settings
from .tune import pack_gains, parameter_names, unpack_gains
from .tune_loss import richardson_differences

ROBUST_TERMS = ("margin", "violation", "position")
"""Names of the per-run terms of :func:`robust_loss`, in the order of ``RobustLoss.terms``."""


class RobustWeights(NamedTuple):
    """Weights of the robust objective (module docstring); traced, so changing them does not recompile.

    Attributes:
        margin: weight of −μ_β, the soft worst-case robust margin (dimensionless).
        violation: weight of the mean lost share of the horizon, mean_r (1 − t_v/T) over violated runs.
        position: weight of the mean (1/T) Σ |e|² Δt, 1/m².
        sharpness: β of the soft minimum over runs; large β → the worst run, small β → the mean.
    """

    margin: float = 1.0
    violation: float = 1.0
    position: float = 0.1
    sharpness: float = 20.0


DEFAULT_ROBUST_WEIGHTS = RobustWeights()


class RobustLoss(NamedTuple):
    """One evaluation of :func:`robust_loss`; per-run arrays have shape (n_starts, n_implementations).

    Attributes:
        loss: the objective (scalar); 0 when no run is trusted.
        soft_margin: μ_β, the soft minimum of the trusted runs' robust margins s_r (scalar).
        worst_margin: the smallest trusted s_r (scalar); < 0 when some run violated.
        score: the robust margin s_r of each run (μ_r, or −v_r for a violated run); NaN where masked.
        margin: μ_r of each run (over the periods it began); NaN where masked (``nonfinite``).
        violation: v_r = 1 − t_v/T of each run (0: no violation); NaN where masked.
        position: p_r of each run, m²; NaN where masked.
        violated: whether each run crossed a bound of D(L), bool.
        violation_time: t_v of each run, s; NaN: none.
        outcome: index into :data:`lbcs_jax.sampled.IMPLEMENTED_OUTCOMES` of each run.
        trusted: the runs in the loss (every label but ``nonfinite``), bool.
        n_trusted: number of trusted runs (scalar int).
        saturation_fraction: fraction of periods with a clipped rotor, each run.
    """

    loss: jax.Array
    soft_margin: jax.Array
    worst_margin: jax.Array
    score: jax.Array
    margin: jax.Array
    violation: jax.Array
    position: jax.Array
    violated: jax.Array
    violation_time: jax.Array
    outcome: jax.Array
    trusted: jax.Array
    n_trusted: jax.Array
    saturation_fraction: jax.Array


def periods(t1: float, rate_hz: float) -> int:
    """Control periods in [0, t1] at ``rate_hz``: ⌈t1·f⌉ (as :func:`lbcs_jax.sampled.grid` counts them)."""
    return max(1, math.ceil(float(t1) * float(rate_hz) * (1 - 1e-12)))


def period_settings(t1: float, rate_hz: float) -> Settings:
    """:class:`~lbcs_jax.Settings` whose saved grid is every control period (n_save = periods + 1)."""
    return Settings(n_save=periods(t1, rate_hz) + 1)


def normalised_margins(xs: jax.Array, params: Params) -> jax.Array:
    """1 − (x_i/b_i)² for the nine bounded entries (φ, θ, ψ, v, w, u, q, p, r) of states ``xs`` (..., 12).

    Equals S_s/S_s,max and D_d/D_d,max of eqs. (11)–(19): 1 at 0, 0 on the bound, negative outside."""
    b = jnp.concatenate([params.limits.angle_max, params.limits.vel_max])
    return 1.0 - (xs[..., 3:12] / b) ** 2


def run_terms(run, params: Params, t1) -> jax.Array:
    """(s_r, μ_r, v_r, p_r) of one :class:`~lbcs_jax.sampled.ImplementedRun` saved at every period
    (module docstring), shape (4,).

    μ_r is the smallest normalised margin over the sample states the run started a period from (and,
    for a run that kept D(L), its end); v_r = 1 − t_v/T for a violated run, else 0; the robust score is
    s_r = −v_r for a violated run, μ_r otherwise. Unreached saved states take the stop state (finite
    arithmetic, and the position frozen at the stop)."""
    valid = run.valid
    violated = run.outcome == VIOLATED
    x_fill = jnp.where(jnp.all(jnp.isfinite(run.x_end)), run.x_end, jnp.zeros(12))
    xs = jnp.where(valid[:, None], jnp.nan_to_num(run.xs), x_fill)
    m = normalised_margins(xs, params)
    # a violated run's states from the stop on lie outside D(L): its margin is over the periods it began
    idx = jnp.arange(xs.shape[0])
    before = valid & jnp.where(violated, idx < run.n_samples, True)
    mu = jnp.min(jnp.where(before[:, None], m, jnp.inf))
    v = jnp.where(violated, 1.0 - jnp.nan_to_num(run.violation_time) / t1, 0.0)
    score = jnp.where(violated, -v, mu)
    e = xs[:-1, 0:3] - params.target.tau  # the period starts k·Δt, k = 0..N−1 (the last entry is the stop)
    p = jnp.mean(jnp.sum(e * e, axis=-1))
    return jnp.stack([score, mu, v, p])


def robust_loss(
    theta: jax.Array,
    x0s: jax.Array,
    params: Params,
    t1,
    implementations: Implementation,
    *,
    weights: RobustWeights = DEFAULT_ROBUST_WEIGHTS,
    groups=("delta",),
    n_save: int,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
    noisy: bool = True,
) -> RobustLoss:
    """The robust objective at gains exp(θ) over every start × implementation (pure; jit/vmap-able).

    Args:
        theta: log gains (k,), :func:`lbcs_jax.tune.pack_gains`.
        x0s: starts (n, 12) strictly inside D(L).
        params: the controller's parameters (the groups are replaced by exp(θ)).
        t1: horizon T, s.
        implementations: a batched :class:`~lbcs_jax.Implementation` (leading axis m on every leaf,
            :func:`lbcs_jax.implemented_sweep.stack_implementations`) sharing one ``control_rate_hz``.
        weights: :class:`RobustWeights` (traced).
        groups, n_save, method, substeps, noisy: static; ``n_save`` must be :func:`periods` + 1 so that every
            period is saved (:func:`robust_loss_and_grad` and :func:`tune_robust` set it); ``noisy``: as
            :func:`~lbcs_jax.sampled.simulate_implemented_batchable`'s (:func:`prepare_problem` sets it).

    Returns:
        :class:`RobustLoss`.
    """
    p = unpack_gains(theta, params, groups=groups)
    settings = Settings(n_save=n_save)
    one_save = jnp.asarray(1, jnp.int32)

    def one(x0, imp):
        run = simulate_implemented_batchable(
            x0, p, t1, imp, one_save, settings=settings, method=method, substeps=substeps, noisy=noisy
        )
        return run_terms(run, p, t1), run.outcome, run.violation_time, run.saturation_fraction

    over_imps = jax.vmap(one, in_axes=(None, 0))
    terms, outcome, t_v, sat = jax.vmap(over_imps, in_axes=(0, None))(x0s, implementations)
    ok = (outcome != NONFINITE) & jnp.all(jnp.isfinite(terms), axis=-1)
    n_ok = jnp.sum(ok)
    safe = jnp.where(ok[..., None], terms, 0.0)
    beta = jnp.asarray(weights.sharpness, jnp.float64)
    lse = jax.scipy.special.logsumexp(jnp.where(ok, -beta * safe[..., 0], -jnp.inf))
    soft = -(lse - jnp.log(jnp.maximum(n_ok, 1))) / beta
    soft = jnp.where(n_ok > 0, soft, 0.0)
    worst = jnp.min(jnp.where(ok, safe[..., 0], jnp.inf))
    denom = jnp.maximum(n_ok, 1)
    mean_v = jnp.sum(jnp.where(ok, safe[..., 2], 0.0)) / denom
    mean_p = jnp.sum(jnp.where(ok, safe[..., 3], 0.0)) / denom
    loss = -weights.margin * soft + weights.violation * mean_v + weights.position * mean_p
    nan = jnp.nan
    return RobustLoss(
        loss=jnp.where(n_ok > 0, loss, 0.0),
        soft_margin=soft,
        worst_margin=jnp.where(n_ok > 0, worst, nan),
        score=jnp.where(ok, terms[..., 0], nan),
        margin=jnp.where(ok, terms[..., 1], nan),
        violation=jnp.where(ok, terms[..., 2], nan),
        position=jnp.where(ok, terms[..., 3], nan),
        violated=outcome == VIOLATED,
        violation_time=t_v,
        outcome=outcome,
        trusted=ok,
        n_trusted=n_ok,
        saturation_fraction=sat,
    )


_STATIC = ("groups", "n_save", "method", "substeps", "noisy")
robust_loss_jit = jax.jit(robust_loss, static_argnames=_STATIC)
"""Compiled :func:`robust_loss`."""


def _loss_and_grad(theta, x0s, params, t1, implementations, *, weights, groups, n_save, method, substeps, noisy):
    def f(th):
        r = robust_loss(
            th,
            x0s,
            params,
            t1,
            implementations,
            weights=weights,
            groups=groups,
            n_save=n_save,
            method=method,
            substeps=substeps,
            noisy=noisy,
        )
        return r.loss, r

    g, r = jax.jacfwd(f, has_aux=True)(theta)
    return r, g


loss_and_grad_jit = jax.jit(_loss_and_grad, static_argnames=_STATIC)
"""Compiled ``(RobustLoss, d loss/d theta)`` by forward mode (the static arguments: :data:`_STATIC`)."""


class Problem(NamedTuple):
    """Checked inputs shared by every evaluation (the static arguments of the compiled functions)."""

    x0s: jax.Array
    params: Params
    t1: float
    implementations: Implementation
    groups: tuple
    n_save: int
    method: str
    substeps: int
    noisy: bool


def prepare_problem(params, x0s, t1, implementations, groups, method, substeps) -> Problem:
    """Check the inputs (one-line ``ValueError`` naming the bad one) and fix the saved grid."""
    require_x64()
    if not isinstance(params, Params):
        raise ValueError(f"params must be an lbcs_jax.Params, got {type(params).__name__}")
    validate_params(params)
    if not isinstance(implementations, Implementation):
        raise ValueError(f"implementations must be an lbcs_jax.Implementation, got {type(implementations).__name__}")
    if np.ndim(implementations.seed) != 1 or np.shape(implementations.seed)[0] == 0:
        raise ValueError(
            "implementations must be a batch (a leading axis on every leaf: "
            "lbcs_jax.implemented_sweep.stack_implementations or sample_implementations)"
        )
    if implementations.control_rate_hz is None:
        raise ValueError("implementations.control_rate_hz is None: the robust objective runs the sampled loop")
    rates = np.unique(np.asarray(implementations.control_rate_hz))
    if rates.size != 1:
        raise ValueError(f"implementations must share one control_rate_hz, got {rates.tolist()}")
    if not (math.isfinite(float(t1)) and float(t1) > 0):
        raise ValueError(f"t1 must be a finite time > 0, got {t1}")
    xa = np.asarray(x0s)
    if xa.ndim != 2 or xa.shape[1] != 12 or xa.shape[0] == 0:
        raise ValueError(f"x0s must have shape (n, 12) with n >= 1, got {xa.shape}")
    if xa.dtype != np.float64 and not np.issubdtype(xa.dtype, np.integer):
        raise ValueError(f"x0s has dtype {xa.dtype}; lbcs_jax computes in float64 only")
    x0s = jnp.asarray(validate_state(xa.astype(np.float64), params, name="x0s"))
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    groups = tuple(groups)
    parameter_names(groups)  # checks the groups
    n_save = periods(t1, float(rates[0])) + 1
    noisy = is_noisy(implementations)
    return Problem(x0s, params, float(t1), implementations, groups, n_save, method, substeps, noisy)


def call_problem(fn, theta, pr: Problem, weights):
    """``fn`` (:data:`robust_loss_jit` or :data:`loss_and_grad_jit`) at ``theta`` on the checked problem ``pr``."""
    return fn(
        theta,
        pr.x0s,
        pr.params,
        pr.t1,
        pr.implementations,
        weights=weights,
        groups=pr.groups,
        n_save=pr.n_save,
        method=pr.method,
        substeps=pr.substeps,
        noisy=pr.noisy,
    )


def check_weights(weights) -> RobustWeights:
    """``weights`` if they are a :class:`RobustWeights` of finite numbers >= 0 with ``sharpness`` > 0, else a
    one-line ``ValueError``."""
    if not isinstance(weights, RobustWeights):
        raise ValueError(f"weights must be a RobustWeights, got {type(weights).__name__}")
    for name, v in weights._asdict().items():
        if not (math.isfinite(float(v)) and float(v) >= 0):
            raise ValueError(f"weights.{name} must be a finite number >= 0, got {v!r}")
    if not float(weights.sharpness) > 0:
        raise ValueError(f"weights.sharpness must be > 0, got {weights.sharpness!r}")
    return weights


def robust_loss_and_grad(
    theta,
    x0s,
    params: Params,
    t1: float,
    implementations: Implementation,
    *,
    weights: RobustWeights = DEFAULT_ROBUST_WEIGHTS,
    groups=("delta",),
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
):
    """:func:`robust_loss` and its gradient with respect to θ, in forward mode (``jax.jacfwd``, module
    docstring: the sampled loop is a ``while_loop``, which reverse mode cannot differentiate).

    Args:
        theta: log gains of ``groups`` (:func:`lbcs_jax.tune.pack_gains`).
        x0s: starts (n, 12) strictly inside D(L).
        params: the controller's parameters.
        t1: horizon T, s, > 0.
        implementations: batched :class:`~lbcs_jax.Implementation` sharing one control rate.
        weights: :class:`RobustWeights`.
        groups: gain groups of θ, from :data:`lbcs_jax.tune.TUNABLE_GROUPS`.
        method, substeps: the integration between samples (:func:`lbcs_jax.sampled.simulate_implemented`).

    Returns:
        ``(RobustLoss, grad)``, grad of θ's shape.

    Raises:
        ValueError: invalid inputs (one line naming the first bad one).
    """
    pr = prepare_problem(params, x0s, t1, implementations, groups, method, substeps)
    theta = jnp.asarray(theta, jnp.float64)
    if theta.shape != (len(parameter_names(pr.groups)),):
        raise ValueError(
            f"theta must have shape ({len(parameter_names(pr.groups))},) for {pr.groups}, got {theta.shape}"
        )
    return call_problem(loss_and_grad_jit, theta, pr, check_weights(weights))


def robust_loss_at(
    params: Params,
    x0s,
    t1: float,
    implementations: Implementation,
    *,
    weights: RobustWeights = DEFAULT_ROBUST_WEIGHTS,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
) -> RobustLoss:
    """:func:`robust_loss` of the gains in ``params`` (checked inputs, compiled, no gradient).

    Returns:
        :class:`RobustLoss`; :func:`evaluate_robust` gives it as a dict.
    """
    pr = prepare_problem(params, x0s, t1, implementations, ("delta",), method, substeps)
    return call_problem(robust_loss_jit, pack_gains(params), pr, check_weights(weights))


def evaluate_robust(
    params: Params,
    x0s,
    t1: float,
    implementations: Implementation,
    *,
    weights: RobustWeights = DEFAULT_ROBUST_WEIGHTS,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
) -> dict:
    """The robust objective of the gains in ``params`` and what it is made of (no gradient).

    Returns:
        dict (strict-JSON ready): ``loss``, ``soft_margin``, ``worst_margin``, ``n_runs``, ``n_trusted``,
        ``n_violated``, ``violation_fraction`` (over all runs), ``earliest_violation_s`` (None: none),
        ``mean_position_m2``, ``mean_saturation_fraction``, and per run (starts × implementations, nested
        lists) ``robust_margin`` (s_r), ``margin`` (μ_r), ``violation_time_s``, ``outcome``.
    """
    r = robust_loss_at(params, x0s, t1, implementations, weights=weights, method=method, substeps=substeps)
    return summary(r)


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def summary(r: RobustLoss) -> dict:
    """A :class:`RobustLoss` as a strict-JSON dict (see :func:`evaluate_robust`)."""
    labels = IMPLEMENTED_OUTCOMES
    viol = np.asarray(r.violated)
    tv = np.asarray(r.violation_time, float)
    return {
        "loss": _num(r.loss),
        "soft_margin": _num(r.soft_margin),
        "worst_margin": _num(r.worst_margin),
        "n_runs": int(viol.size),
        "n_trusted": int(r.n_trusted),
        "n_violated": int(viol.sum()),
        "violation_fraction": float(viol.mean()),
        "earliest_violation_s": _num(np.min(tv[viol])) if viol.any() else None,
        "mean_position_m2": _num(np.nanmean(np.asarray(r.position))) if int(r.n_trusted) else None,
        "mean_saturation_fraction": float(np.mean(np.asarray(r.saturation_fraction))),
        "robust_margin": [[_num(v) for v in row] for row in np.asarray(r.score)],
        "margin": [[_num(v) for v in row] for row in np.asarray(r.margin)],
        "violation_time_s": [[_num(v) for v in row] for row in tv],
        "outcome": [[labels[int(o)] for o in row] for row in np.asarray(r.outcome)],
    }


def check_robust_gradient(
    params: Params,
    x0s,
    t1: float,
    implementations: Implementation,
    *,
    weights: RobustWeights = DEFAULT_ROBUST_WEIGHTS,
    groups=("delta",),
    step: float = 1e-4,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
) -> dict:
    """Compare the forward-mode gradient of :func:`robust_loss` with central finite differences in θ.

    Differences with ``step`` and ``step/10`` are combined by Richardson extrapolation, as
    :func:`lbcs_jax.tune.check_gradient` does; a large ``fd_consistency`` says the loss is not smooth at
    that scale (a crossing appearing, the worst moment jumping) and neither number should be trusted.

    Returns:
        dict: ``names``, ``loss``, ``grad``, ``fd``, ``fd_small``, ``fd_richardson``, ``rel_err`` =
        ‖grad − fd_richardson‖∞/‖fd_richardson‖∞, ``fd_consistency`` = ‖fd − fd_small‖∞/‖fd_richardson‖∞,
        ``violated_changed`` (whether a perturbed evaluation had another set of violated runs), ``step``.
    """
    if not step > 0:
        raise ValueError(f"step must be > 0, got {step}")
    pr = prepare_problem(params, x0s, t1, implementations, groups, method, substeps)
    w = check_weights(weights)
    theta = pack_gains(params, groups=pr.groups)
    r, g = call_problem(loss_and_grad_jit, theta, pr, w)

    def loss_at(th):
        ri = call_problem(robust_loss_jit, th, pr, w)
        return float(ri.loss), np.asarray(ri.violated)

    f1, f2, fr, changed = richardson_differences(loss_at, theta, step, np.asarray(r.violated))
    g = np.asarray(g)
    scale = max(float(np.max(np.abs(fr))), 1e-300)
    return {
        "names": parameter_names(pr.groups),
        "loss": float(r.loss),
        "grad": g.tolist(),
        "fd": f1.tolist(),
        "fd_small": f2.tolist(),
        "fd_richardson": fr.tolist(),
        "rel_err": float(np.max(np.abs(g - fr)) / scale),
        "fd_consistency": float(np.max(np.abs(f1 - f2)) / scale),
        "violated_changed": changed,
        "step": step,
    }
