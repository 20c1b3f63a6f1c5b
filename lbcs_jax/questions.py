"""The questions a sweep answers, from its rows: the attracted fraction (:func:`roa_summary`) and the
certificate questions (:func:`question_summary`), each over the samples where it is resolved, with a
Wilson interval.

Pure numpy on the rows of :class:`~lbcs_jax.sweep.SweepResult` (or anything with the same fields, as
tune's ``BatchLoss``): no integration here, so :mod:`lbcs_jax.plotting` and :mod:`lbcs_jax.tune` read
the answers without the engines.
"""

import math
import warnings

import numpy as np

from .outcomes import CONVERGED, NOT_CONVERGED, OUTCOMES, UNRESOLVED


def wilson_interval(k: int, n: int, *, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k/n (default 95 %).

    Returns (0, 1) for n = 0. At k = 0 the lower end is exactly 0 and at k = n the upper end exactly 1
    (the formula's values there, which rounding would move off the observed fraction).
    """
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


RESOLVED = (CONVERGED, NOT_CONVERGED)


def _attracted(o, resolved) -> dict:
    k, m, n = int(np.sum(resolved & (o == CONVERGED))), int(np.sum(resolved)), int(o.size)
    lo, hi = wilson_interval(k, m)
    return {
        "n_resolved": m,
        "n_unresolved": n - m,
        "n_attracted": k,
        "roa_fraction": k / m if m else None,
        "ci_low": lo,
        "ci_high": hi,
        "fraction_if_unresolved_fail": k / n if n else None,
        "fraction_if_unresolved_succeed": (k + n - m) / n if n else None,
    }


def _modelled(res) -> np.ndarray:
    """(n,) bool: the samples whose lateral motion the mirror model replaced somewhere (False where ``res``
    has no ``modelled_from``, e.g. tune's ``BatchLoss``)."""
    m = getattr(res, "modelled_from", None)
    return np.zeros(np.shape(res.outcome), bool) if m is None else np.isfinite(np.asarray(m, float))


def roa_summary(res, *, t1: float | None = None) -> dict:
    """Attracted fraction with a Wilson 95 % interval over the *resolved* samples.

    A sample is attracted when its outcome is ``converged`` (all integrity checks passed);
    ``not_converged`` is a trusted "not attracted". Every other label is untrustworthy or
    unfinished and is counted separately in ``n_unresolved``, never as either; the bounds
    ``fraction_if_unresolved_fail``/``..._succeed`` say how far they could move the answer.
    A sample whose lateral motion the mirror model replaced somewhere (``lateral="mirror"``) is
    unresolved here too; where there are any, ``n_modelled`` counts them and ``if_mirror_law`` holds the
    same numbers with the model's labels counted. With the horizon ``t1`` (s) the summary also has
    ``questions`` (:func:`question_summary`).
    """
    o = np.asarray(res.outcome)
    modelled = _modelled(res)
    finished = np.isin(o, RESOLVED)
    out = {"n": int(o.size), **_attracted(o, finished & ~modelled)}
    out["counts"] = {name: int(np.sum(o == i)) for i, name in enumerate(OUTCOMES)}
    if np.any(modelled):
        out["n_modelled"] = int(np.sum(modelled))
        out["if_mirror_law"] = _attracted(o, finished)
    if t1 is not None:
        out["questions"] = question_summary(res, t1)
    return out


def answer_counts(yes, no, name: str) -> dict:
    """One question's counts from its per-sample ``yes`` and ``no`` masks (n,): ``n_yes``, ``n_no``,
    ``n_unresolved``, the fraction with its Wilson interval and its bounds over the unresolved samples.
    A sample in both (a trusted integration against a certificate) is counted as unresolved, in
    ``n_inconsistent``, with a ``RuntimeWarning`` naming the question ``name``."""
    yes, no = np.asarray(yes, bool), np.asarray(no, bool)
    both = yes & no  # a certificate and a trusted integration disagree: the integration was not accurate
    if np.any(both):
        warnings.warn(
            f"{int(both.sum())} sample(s) answer '{name}' both yes and no (an inaccurate integration against "
            "a certificate); counted as unresolved",
            RuntimeWarning,
            stacklevel=3,
        )
        yes, no = yes & ~both, no & ~both
    k, m, n = int(np.sum(yes)), int(np.sum(yes | no)), int(yes.size)
    lo, hi = wilson_interval(k, m)
    return {
        "n_yes": k,
        "n_no": m - k,
        "n_unresolved": n - m,
        "fraction": k / m if m else None,
        "ci_low": lo,
        "ci_high": hi,
        # of all samples, whatever the unresolved ones turn out to be
        "fraction_if_unresolved_no": k / n if n else None,
        "fraction_if_unresolved_yes": (k + n - m) / n if n else None,
        "n_inconsistent": int(both.sum()),
    }


def _certified_by(t, until, t1) -> np.ndarray:
    """Whether a certificate that first held at ``t`` (n,) (0: at x0, NaN: never) holds by t1 on the
    trusted part [0, ``until``] (n,)."""
    t = np.asarray(t)
    return (t == 0) | (np.isfinite(t) & (t <= np.minimum(until, t1)))


def question_answers(res, t1: float) -> dict:
    """Per-sample yes/no masks (n,) for the questions of :func:`question_summary`:
    ``{name: (yes, no)}``; a sample in neither is unresolved for that question."""
    o = np.asarray(res.outcome)
    finished = np.isin(o, RESOLVED)
    at_t1 = np.isclose(np.asarray(res.t_end, float), t1, rtol=1e-9, atol=0.0)
    off = finished & ~at_t1
    if np.any(off):
        raise ValueError(
            f"t1 = {t1} is not the sweep's horizon (finished samples end at {np.asarray(res.t_end)[off][0]})"
        )
    until = np.asarray(res.trusted_until)
    full = finished & (until >= t1)  # trusted over the whole horizon
    reach = np.asarray(res.reach_time)
    reached = np.isfinite(reach) & (reach <= np.minimum(until, t1))
    # the trap reads L alone: trusted where the two runs' L agree, to the end for its "no"
    L_until = np.asarray(res.L_trusted_until)
    L_full = np.isin(o, (*RESOLVED, UNRESOLVED)) & at_t1 & (L_until >= t1)
    trapped = _certified_by(res.trapped_time, L_until, t1)
    cannot_settle = np.asarray(res.settle_bound) > t1
    settled = o == CONVERGED
    modelled = _modelled(res)
    # the rest level certifies "settled" from L alone, whatever the positions' label or the model
    at_rest = _certified_by(res.rest_time, L_until, t1)
    not_settled = ~settled & ((o == NOT_CONVERGED) | cannot_settle)
    out = {
        "reaches": (reached, (full & np.asarray(res.misses_target, bool)) | (np.asarray(res.reach_bound) > t1)),
        "certified_trapped": (trapped, ~trapped & L_full),
        "settled": ((settled & ~modelled) | at_rest, not_settled & (~modelled | cannot_settle)),
        "cannot_settle": (cannot_settle, (settled & ~modelled) | at_rest),
    }
    if np.any(modelled):  # the label's answer where it rests on the mirror model too
        out["settled_if_mirror_law"] = (settled | at_rest, not_settled)
    return out


def question_summary(res, t1: float) -> dict:
    """The questions a sweep answers, each over the samples where it is resolved, with a Wilson
    95 % interval and its own unresolved count (docs/certificates.md):

    - ``reaches``: within r_τ of the target at a trusted saved time ≤ t1 (yes), or provably never within
      r_τ over a run trusted to t1 (``misses_target``: between saved times too), or the velocity bounds
      forbid it before t1 (no);
    - ``certified_trapped``: the trap certificate holds at a time ≤ t1 where L is trusted (or at x0),
      so the vehicle stays within r_τ for all later time (yes); "no" means not certified over a run
      whose L is trusted to t1 — not that it escapes;
    - ``settled``: ``converged`` at t1, or L below the rest level at a time ≤ t1 where L is trusted
      (``rest_time``) (yes); ``not_converged``, or the band proves it cannot be in the settled set by
      t1 (no);
    - ``cannot_settle``: the band decides "not settled at t1" (yes; ``n_from_x0`` of them from L(x0)
      alone, without integration); "no" are the settled samples;
    - ``settled_if_mirror_law`` (only where some sample's lateral motion was modelled,
      ``lateral="mirror"``): ``settled`` with the model's answers counted; ``settled`` itself leaves a
      modelled sample unresolved unless the band or the rest level decides it.

    ``t1`` must be the sweep's horizon (``ValueError`` otherwise). A sample answered both yes and no (a
    trusted integration against a certificate: it was not accurate enough) is counted as unresolved,
    in ``n_inconsistent``, with a warning. Each answer has ``n_yes``, ``n_no``, ``n_unresolved``,
    ``fraction`` = yes/(yes + no) with its
    Wilson interval ``ci_low``/``ci_high``, and the fractions of all samples if every unresolved one
    were no or yes (``fraction_if_unresolved_no``/``_yes``): for ``certified_trapped`` on stalled
    samples only "yes" can be resolved, so ``fraction_if_unresolved_no`` is the honest lower bound.
    """
    out = {k: answer_counts(*v, k) for k, v in question_answers(res, t1).items()}
    out["cannot_settle"]["n_from_x0"] = int(np.sum(np.asarray(res.settle_bound_x0) > t1))
    out["t1"] = float(t1)
    return out
