"""Tuning the LbCS gains for robustness, through the implemented loop: :func:`tune_robust` runs optax on the
robust objective of :mod:`lbcs_jax.robust_objective` (the worst robust margin over starts and sampled
implementations, its gradient by forward mode) over the implementations of :func:`sample_implementations`
(the ±10 % mass corners with the full wind, then seeded draws). The objective's names are re-exported here.
"""

import math
import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import optax

from .implementation import Implementation
from .implemented_sweep import sample_seeds, stack_implementations
from .params import Params
from .robust_objective import (
    DEFAULT_ROBUST_WEIGHTS,
    RobustWeights,
    call_problem,
    check_weights,
    loss_and_grad_jit,
    prepare_problem,
    summary,
)
from .robust_objective import ROBUST_TERMS as ROBUST_TERMS  # re-exported: the objective's public names
from .robust_objective import RobustLoss as RobustLoss
from .robust_objective import check_robust_gradient as check_robust_gradient
from .robust_objective import evaluate_robust as evaluate_robust
from .robust_objective import normalised_margins as normalised_margins
from .robust_objective import period_settings as period_settings
from .robust_objective import periods as periods
from .robust_objective import robust_loss as robust_loss
from .robust_objective import robust_loss_and_grad as robust_loss_and_grad
from .robust_objective import robust_loss_at as robust_loss_at
from .robust_objective import run_terms as run_terms
from .robustness_claim import ROBUSTNESS_CONDITIONS, RobustnessConditions, wind_force
from .sampled import DEFAULT_METHOD, DEFAULT_SUBSTEPS
from .tune import make_optimizer, pack_gains, unpack_gains


def sample_implementations(
    n: int,
    *,
    seed: int = 0,
    conditions: RobustnessConditions = ROBUSTNESS_CONDITIONS,
    rotor_limits: bool = True,
) -> Implementation:
    """A batch of ``n`` implementations at ``conditions`` (:data:`lbcs_jax.robustness_claim.ROBUSTNESS_CONDITIONS`):
    the control rate and delay, thrust-to-weight (``rotor_limits``), the plant's mass factor and the wind.

    The first two are the corners the robustness row runs (mass 1 ± ``mass_error`` with the full wind,
    :func:`lbcs_jax.robustness_claim.wind_force`); the others draw, from ``seed``, the mass factor uniform
    in [1 − mass_error, 1 + mass_error] and the wind speed uniform in [0, wind_speed_mps] along
    ``wind_direction`` (force ∝ speed², as :func:`~lbcs_jax.robustness_claim.wind_force`). Every sample
    gets its own noise/gust seed (none is switched on by these conditions).

    Args:
        n: number of implementations, >= 1 (n = 1: the mass +error corner only).
        seed: seed of the draws, integer >= 0.
        conditions: :class:`~lbcs_jax.robustness_claim.RobustnessConditions`.
        rotor_limits: pass the command through eq. (4) and the rotor limits (``thrust_to_weight``).

    Returns:
        Batched :class:`~lbcs_jax.Implementation` (leading axis n).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    e = float(conditions.mass_error)
    full = wind_force(conditions)
    corners = [(1.0 + e, 1.0), (1.0 - e, 1.0)][:n]
    draws = [(rng.uniform(1.0 - e, 1.0 + e), rng.uniform(0.0, 1.0)) for _ in range(n - len(corners))]
    seeds = sample_seeds(seed, n)
    imps = []
    for i, (mf, s) in enumerate(corners + draws):
        imps.append(
            Implementation(
                control_rate_hz=float(conditions.control_rate_hz),
                delay_periods=int(conditions.delay_periods),
                thrust_to_weight=float(conditions.thrust_to_weight) if rotor_limits else None,
                m_factor=float(mf),
                wind=tuple(float(f) for f in full * s * s),
                seed=int(seeds[i]),
            )
        )
    return stack_implementations(imps)


class RobustTuneResult(NamedTuple):
    """Outcome of :func:`tune_robust`.

    Attributes:
        initial_params, best_params, final_params: :class:`~lbcs_jax.Params` at the start, at the
            evaluated step with the lowest loss, and after the last update.
        best_step: step of ``best_params``.
        history: one dict per evaluated step: ``step``, ``theta``, ``gains``, ``loss``, ``soft_margin``,
            ``worst_margin``, ``n_violated``, ``violation_fraction``, ``earliest_violation_s``,
            ``mean_position_m2``, ``grad`` (None for non-finite entries), ``wall_s``; the last also
            ``stopped``.
        stopped: ``steps``, ``no_trusted_run`` or ``non_finite_gradient``.
        wall_time_s: total wall time, s.
        groups: the tuned groups.
        implementations: the batch of implementations it tuned against.
    """

    initial_params: Params
    best_params: Params
    final_params: Params
    best_step: int
    history: list
    stopped: str
    wall_time_s: float
    groups: tuple
    implementations: Implementation

    def __repr__(self) -> str:
        try:
            b = next(r for r in self.history if r["step"] == self.best_step)
            first = self.history[0]
            return (
                f"RobustTuneResult({self.stopped} after {len(self.history)} evaluated steps; best step "
                f"{self.best_step}: worst margin {b['worst_margin']:.4g} (start {first['worst_margin']:.4g}), "
                f"{b['n_violated']} violated (start {first['n_violated']}); {float(self.wall_time_s):.1f} s)"
            )
        except Exception:
            return f"RobustTuneResult(stopped={self.stopped!r})"

    def gains(self, which: str = "best") -> dict:
        """The tuned groups of ``initial``, ``best`` or ``final`` params as lists."""
        p = {"initial": self.initial_params, "best": self.best_params, "final": self.final_params}[which]
        return {g: np.asarray(getattr(p.gains, g)).tolist() for g in self.groups}


def _history_row(k: int, theta, params: Params, groups, s: dict, g: np.ndarray, wall_s: float) -> dict:
    """One step's row of :attr:`RobustTuneResult.history`: θ, the gains, the objective's summary ``s``, the
    gradient ``g`` (None where not finite) and the time since the start."""
    gains = unpack_gains(theta, params, groups=groups).gains
    return {
        "step": k,
        "theta": [float(v) for v in np.asarray(theta)],
        "gains": {grp: np.asarray(getattr(gains, grp)).tolist() for grp in groups},
        **{key: s[key] for key in ("loss", "soft_margin", "worst_margin", "n_violated", "violation_fraction")},
        "earliest_violation_s": s["earliest_violation_s"],
        "mean_position_m2": s["mean_position_m2"],
        "grad": [float(v) if np.isfinite(v) else None for v in g],
        "wall_s": wall_s,
    }


def tune_robust(
    params: Params,
    x0s,
    t1: float,
    *,
    implementations: Implementation | None = None,
    n_implementations: int = 4,
    conditions: RobustnessConditions = ROBUSTNESS_CONDITIONS,
    seed: int = 0,
    groups=("delta",),
    weights: RobustWeights = DEFAULT_ROBUST_WEIGHTS,
    optimizer=None,
    steps: int = 10,
    progress: bool = True,
    callback=None,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
) -> RobustTuneResult:
    """Tune the log gains of ``groups`` on the robust objective through the implemented loop.

    Each step evaluates :func:`robust_loss_and_grad` at θ_k and applies one optimiser update; the run
    stops after row ``steps`` (``steps`` updates give ``steps + 1`` rows), or at once when no run is
    trusted or the gradient is not finite. The best row is the one with the lowest loss.

    Args:
        params: starting parameters (the controller's; the tuned groups start at their values).
        x0s: starts (n, 12) strictly inside D(L).
        t1: horizon T of each run, s.
        implementations: batched :class:`~lbcs_jax.Implementation` to tune against; default
            :func:`sample_implementations` (``n_implementations``, ``conditions``, ``seed``).
        n_implementations, conditions, seed: the default batch (ignored when ``implementations`` is given).
        groups: gain groups to tune, from :data:`lbcs_jax.tune.TUNABLE_GROUPS`.
        weights: :class:`RobustWeights`.
        optimizer: optax ``GradientTransformation``; default :func:`lbcs_jax.tune.make_optimizer` with
            learning rate 0.1 (Adam, log-gain units).
        steps: number of updates, >= 0.
        progress: a tqdm bar with the loss, worst margin and violated count.
        callback: called as ``callback(row)`` after each history row.
        method, substeps: the integration between samples.

    Returns:
        :class:`RobustTuneResult`.

    Raises:
        ValueError: invalid inputs (one line naming the first bad one).
    """
    t_start = time.perf_counter()
    if implementations is None:
        implementations = sample_implementations(n_implementations, seed=seed, conditions=conditions)
    pr = prepare_problem(params, x0s, t1, implementations, groups, method, substeps)
    w = check_weights(weights)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
    optimizer = make_optimizer() if optimizer is None else optimizer
    theta = pack_gains(params, groups=pr.groups)
    opt_state = optimizer.init(theta)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps + 1, desc="tune_robust", unit="step")
    history, stopped = [], "steps"
    for k in range(steps + 1):
        r, g = call_problem(loss_and_grad_jit, theta, pr, w)
        g = np.asarray(g)
        finite = bool(np.all(np.isfinite(g)))
        row = _history_row(k, theta, params, pr.groups, summary(r), g, time.perf_counter() - t_start)
        history.append(row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=row["loss"], worst_margin=row["worst_margin"], violated=row["n_violated"])
        if callback is not None:
            callback(row)
        if int(r.n_trusted) == 0:
            stopped = "no_trusted_run"
        elif not finite:
            stopped = "non_finite_gradient"
        if stopped != "steps":
            row["stopped"] = stopped
            break
        if k < steps:
            updates, opt_state = optimizer.update(jnp.asarray(g), opt_state, theta)
            theta = optax.apply_updates(theta, updates)
    else:
        history[-1]["stopped"] = stopped
    if bar is not None:
        bar.close()
    best = min(history, key=lambda row: math.inf if row["loss"] is None else row["loss"])
    return RobustTuneResult(
        initial_params=params,
        best_params=unpack_gains(jnp.asarray(best["theta"]), params, groups=pr.groups),
        final_params=unpack_gains(theta, params, groups=pr.groups),
        best_step=best["step"],
        history=history,
        stopped=stopped,
        wall_time_s=time.perf_counter() - t_start,
        groups=pr.groups,
        implementations=implementations,
    )
