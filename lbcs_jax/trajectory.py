"""A labelled integration: :class:`Trajectory`, the labels and checks of one run
(:func:`label_solution`) and the comparison of two runs of the same problem
(:func:`verify_trajectories`, :func:`axis_parted_at`).

Every integrator (:mod:`lbcs_jax.integrators`) and every lane engine (:mod:`lbcs_jax.lanes`,
:mod:`lbcs_jax.crossing_lanes`) ends in :func:`label_solution`, so a trajectory is labelled by the same
rules whichever way it was integrated. The ``settings`` arguments are :class:`~lbcs_jax.Settings`
(read for their tolerances only). All functions are pure (jit/vmap-able).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .formulation import FORMULATIONS
from .outcomes import (
    CONVERGED,
    EVENT_OCCURRED,
    LEFT_DOMAIN,
    LYAPUNOV_INCREASE,
    MAX_STEPS,
    MAX_STEPS_REACHED,
    NONFINITE,
    NOT_CONVERGED,
    OUTCOMES,
    SOLVER_FAILED,
    SUCCESSFUL,
    UNRESOLVED,
)
from .params import Params


class Trajectory(NamedTuple):
    """Result of :func:`lbcs_jax.simulate`; every field is an array (batched under ``vmap``).

    Attributes:
        ts: saved times (n_save,), s. Entries after an early stop are NaN (see ``valid``).
        xs: saved states (n_save, 12), eq. (5) order; NaN after an early stop.
        ys: the same in the formulation's internal coordinates (n_save, 12) — for
            ``barrier``: (position error, angles, η); they carry more digits than ``xs``.
        L: L(x(t)) at the saved times (n_save,); NaN after an early stop or outside D(L).
        valid: which saved entries were reached (n_save,), bool.
        outcome: index into :data:`OUTCOMES`, int.
        event_time: time of the first failure (the stop of the integration for
            ``left_domain``/``nonfinite``/``max_steps``/``solver_failed``, the first
            saved time of excess rise for ``lyapunov_increase``); NaN if none.
        t_end: last time the integrator reached, s.
        x_end: state at ``t_end`` (12,).
        final_distance: |position − τ| at ``t_end``, m (from the internal state).
        max_L_rise: largest rise of L above its running minimum over the saved times.
        min_margin: smallest of S1..S3, D1..D6 over the saved times (> 0 inside D(L)).
        num_steps, num_accepted, num_rejected: solver statistics.
        solver_result: diffrax ``RESULTS`` index (0 = successful).
        parted_at: with ``verify``, the first saved time at which the two independent
            integrations differ by more than the tolerance (NaN: never, or not verified).
        verify_max_diff: with ``verify``, the largest position difference (m) up to the
            end of the shorter run (NaN if not verified).
        L_parted_at: with ``verify``, the first saved time at which the two runs' L differ by more
            than ``lyap_atol + verify_L_rtol·|L|``, or ``a`` saved a state ``b`` did not reach, or the
            mirror model took over (NaN: never, or not verified). L stays confirmed long after the
            positions part (scenario 2: 7 digits at 95 s), and the trap and band certificates read L
            alone (docs/certificates.md).
        modelled: the saved times inside a ball of the mirror model (n_save,), bool (all False without it).
        modelled_from: with ``lateral="mirror"``, the time the mirror model first replaced the
            lateral motion (entry into a ball), s: from there on the lateral phase is the model's, and
            ``ys`` holds the lateral state at rest inside each ball (L adds the part set aside). NaN:
            never.
        n_modelled: the number of ball passages the mirror model replaced (0 without it).
    """

    ts: jax.Array
    xs: jax.Array
    ys: jax.Array
    L: jax.Array
    valid: jax.Array
    outcome: jax.Array
    event_time: jax.Array
    t_end: jax.Array
    x_end: jax.Array
    final_distance: jax.Array
    max_L_rise: jax.Array
    min_margin: jax.Array
    num_steps: jax.Array
    num_accepted: jax.Array
    num_rejected: jax.Array
    solver_result: jax.Array
    parted_at: jax.Array
    verify_max_diff: jax.Array
    L_parted_at: jax.Array
    modelled: jax.Array
    modelled_from: jax.Array
    n_modelled: jax.Array

    @property
    def label(self):
        """Outcome as a string (or a numpy array of strings for a batch)."""
        o = np.asarray(self.outcome)
        if o.ndim == 0:
            return OUTCOMES[int(o)]
        return np.asarray(OUTCOMES, dtype=object)[o]

    def __repr__(self) -> str:
        # Short: label, horizon, steps and shape (a batch: its label counts), not 16 arrays.
        xs = f"xs {tuple(np.shape(self.xs))}"
        try:
            o = np.asarray(self.outcome)
            if o.ndim == 0:
                n = int(self.n_modelled)
                model = f", lateral modelled in {n} ball(s) from {float(self.modelled_from):g} s" if n else ""
                head = f"Trajectory({OUTCOMES[int(o)]}, t_end={float(self.t_end):g} s, {int(self.num_steps)} steps"
                return f"{head}{model}, {xs})"
            counts = np.bincount(o.ravel(), minlength=len(OUTCOMES))
            labels = ", ".join(f"{c} {k}" for k, c in zip(OUTCOMES, counts, strict=False) if c)
            n = o.shape[0] if o.ndim == 1 else o.shape
            return f"Trajectory(batch of {n}: {labels}; {xs})"
        except Exception:  # traced or placeholder fields (jit, tree_map): no values to show
            return f"Trajectory({xs})"

    def plot(self, params: Params, *, title: str = ""):
        """Overview figure (:func:`lbcs_jax.plotting.plot_trajectory`): path, position error, attitude,
        velocities and L(t) of an unbatched trajectory; ``params`` are the ones it was simulated with.

        Returns:
            A matplotlib ``Figure`` (``fig.savefig(path)``; in a notebook it shows itself)."""
        # Imported here, not at the top: plotting needs matplotlib, which a simulation does not.
        from .plotting import plot_trajectory

        if np.ndim(self.outcome) != 0:
            raise ValueError("plot() draws one trajectory; index a batch first, e.g. jax.tree.map(lambda a: a[0], tr)")
        return plot_trajectory(self, params, title=title)


def label_solution(
    ts, ts_saved, ys_saved, t_end, y_end, result, stats, params: Params, settings, *, mirrored=None
) -> Trajectory:
    """Label one integration and compute its integrity checks (pure; shared by every integrator
    of :mod:`lbcs_jax.integrators` and the lane engines of :mod:`lbcs_jax.engines`).

    Args:
        ts: the save grid (n_save,), s.
        ts_saved: the times the integrator saved (n_save,): ``ts`` where reached, ``inf`` after the stop.
        ys_saved: internal states at ``ts_saved`` (n_save, 12).
        t_end, y_end: where the integration stopped (scalar, (12,) internal).
        result: diffrax ``RESULTS`` code (int scalar): successful, max_steps_reached, event_occurred
            (the stop condition: outside D(L) or non-finite) or a solver failure.
        stats: (num_steps, num_accepted, num_rejected).
        params: :class:`~lbcs_jax.Params`; settings: :class:`~lbcs_jax.Settings`.
        mirrored: ``None``, or the mirror model's record from :func:`lbcs_jax.crossing.solve`
            ``(aside (n_save,), inside (n_save,), passages)``: L adds the part set aside inside a ball;
            a ``converged`` or ``not_converged`` answer becomes ``unresolved`` where a passage broke the
            law's premise (asymmetric), and ``converged`` where the run ends inside a ball (its lateral
            state set aside).
    """
    s = settings
    form = FORMULATIONS[s.formulation]
    ts_grid, ys_grid = ts_saved, ys_saved
    valid = jnp.isfinite(ts_grid) & (ts_grid <= t_end)
    ys = jnp.where(valid[:, None], ys_grid, jnp.nan)
    xs = jax.vmap(form.from_internal, (0, None))(ys, params)
    x_end = form.from_internal(y_end, params)
    ts_out = jnp.where(valid, ts, jnp.nan)

    margins = jax.vmap(form.margins, (0, None))(ys, params)
    inside = jnp.all(margins > 0, axis=-1) & valid
    L = jax.vmap(form.lyapunov, (0, None))(ys, params)
    if mirrored is not None:
        L = L + mirrored[0]  # the lateral part set aside inside a ball
    L = jnp.where(inside, L, jnp.nan)
    min_margin = jnp.min(jnp.where(valid[:, None], margins, jnp.inf))

    rise, excess = _lyapunov_rise(L, inside, s)
    max_rise = jnp.max(rise)
    first_excess = jnp.argmax(excess)
    any_excess = jnp.any(excess)

    event = result == EVENT_OCCURRED
    finite_end = jnp.all(jnp.isfinite(y_end)) & jnp.isfinite(t_end)
    left = ~jnp.all(form.margins(y_end, params) > 0) | jnp.any(valid & ~inside)
    dist, at_target = _settled(y_end, x_end, params, s, form)
    reached_t1 = result == SUCCESSFUL

    outcome = jnp.select(
        [
            ~finite_end,
            left,
            any_excess,  # a rise of L before a stall makes the reached part wrong too
            result == MAX_STEPS_REACHED,
            ~(reached_t1 | event),
            at_target,
        ],
        [NONFINITE, LEFT_DOMAIN, LYAPUNOV_INCREASE, MAX_STEPS, SOLVER_FAILED, CONVERGED],
        default=NOT_CONVERGED,
    )
    if mirrored is not None:
        passages = mirrored[2]
        doubt = passages.asymmetric | (passages.inside_end & (outcome == CONVERGED))
        outcome = jnp.where(doubt & ((outcome == CONVERGED) | (outcome == NOT_CONVERGED)), UNRESOLVED, outcome)
    outside_saved = valid & ~inside
    first_outside = first_saved_time(ts, outside_saved, jnp.inf)
    event_time = jnp.select(
        [outcome == LYAPUNOV_INCREASE, outcome == LEFT_DOMAIN, (outcome == CONVERGED) | (outcome == NOT_CONVERGED)],
        [ts[first_excess], jnp.minimum(first_outside, t_end), jnp.nan],
        default=t_end,
    )
    nan = jnp.full((), jnp.nan)
    return Trajectory(
        ts=ts_out,
        xs=xs,
        ys=ys,
        L=L,
        valid=valid,
        outcome=outcome.astype(jnp.int32),
        event_time=event_time,
        t_end=t_end,
        x_end=x_end,
        final_distance=dist,
        max_L_rise=max_rise,
        min_margin=min_margin,
        num_steps=stats[0],
        num_accepted=stats[1],
        num_rejected=stats[2],
        solver_result=result,
        parted_at=nan,
        verify_max_diff=nan,
        L_parted_at=nan,
        modelled=jnp.zeros(ts.shape, bool) if mirrored is None else mirrored[1] & valid,
        modelled_from=nan if mirrored is None else jnp.where(mirrored[2].count > 0, mirrored[2].first, jnp.nan),
        n_modelled=jnp.zeros((), jnp.int32) if mirrored is None else mirrored[2].count.astype(jnp.int32),
    )


def _lyapunov_rise(L, inside, s):
    """The rise of L (n_save,) above its running minimum over the saved times ``inside`` D(L), and where
    it exceeds ``lyap_atol + lyap_rtol·|running min|``: L must be non-increasing (eq. 29)."""
    L_for_min = jnp.where(inside, L, jnp.inf)
    run_min = jax.lax.cummin(L_for_min)
    rise = jnp.where(inside, L - run_min, 0.0)
    return rise, rise > s.lyap_atol + s.lyap_rtol * jnp.abs(run_min)


def _settled(y_end, x_end, params: Params, s, form):
    """The end's distance to the target, m, and whether the end lies in the settled set: within the target
    radius, speeds and rates within ``speed_tol``/``rate_tol``, angles within ``angle_tol_frac`` of
    their bounds."""
    e_end = form.position_error(y_end, params)
    dist = jnp.sqrt(jnp.sum(e_end * e_end))
    at_target = (
        (dist <= params.target.radius)
        & (jnp.max(jnp.abs(x_end[6:9])) <= s.speed_tol)
        & (jnp.max(jnp.abs(x_end[9:12])) <= s.rate_tol)
        & jnp.all(jnp.abs(x_end[3:6]) <= s.angle_tol_frac * params.limits.angle_max)
    )
    return dist, at_target


def first_saved_time(ts, mask, never=jnp.nan) -> jax.Array:
    """The first of the saved times ``ts`` (n,) where ``mask`` (n,) holds, s; ``never`` if none. Pure."""
    return jnp.where(jnp.any(mask), ts[jnp.argmax(mask)], never)


def _compared(a: Trajectory, b: Trajectory, params: Params, sa, sb):
    """Position errors of both runs (n_save, 3), where both are compared (n_save,), where ``a`` has a
    saved state that ``b`` does not confirm (n_save,), and where the mirror model took over (NaN: never).

    ``b`` confirms nothing where it stopped before ``a`` or where its model took over while ``a`` was
    still integrating (``b.modelled_from`` < ``a.modelled_from``, or ``a`` never modelled): there
    ``b``'s positions are a model's, not an integration's."""
    if sa.n_save != sb.n_save:
        raise ValueError("verification needs the same n_save for both runs")
    ea = jax.vmap(FORMULATIONS[sa.formulation].position_error, (0, None))(a.ys, params)
    eb = jax.vmap(FORMULATIONS[sb.formulation].position_error, (0, None))(b.ys, params)
    # the mirror model's lateral phase is *a* phase, different at each tolerance: compare up to it
    cut = jnp.fmin(a.modelled_from, b.modelled_from)
    before = jnp.isnan(cut) | (a.ts < cut)
    b_modelled = a.valid & (a.ts >= cut) & ~(a.ts >= a.modelled_from)  # NaN compares False: never modelled
    return ea, eb, a.valid & b.valid & before, (a.valid & ~b.valid & before) | b_modelled, cut


def verify_trajectories(a: Trajectory, b: Trajectory, params: Params, sa, sb) -> Trajectory:
    """Compare two integrations of the same problem on the same grid; return ``a`` with
    ``parted_at``, ``verify_max_diff``, ``L_parted_at`` set and the outcome ``unresolved`` where a
    ``converged``/``not_converged`` answer is not confirmed by ``b`` up to ``a.t_end`` (with the mirror
    model, positions are compared up to where either run's model took over, the labels still; where
    ``b``'s model took over first, ``a``'s positions from there are unconfirmed: a parting).

    Pure (jit/vmap-able); ``sa``, ``sb`` are the settings used for ``a`` and ``b``.
    """
    ea, eb, both, unconfirmed, cut = _compared(a, b, params, sa, sb)
    diff = jnp.where(both, jnp.linalg.norm(ea - eb, axis=-1), 0.0)
    tol = sa.verify_atol + sa.verify_rtol * jnp.linalg.norm(jnp.where(both[:, None], ea, 0.0), axis=-1)
    parted = both & ~(diff <= tol)  # a NaN is no agreement
    # Where b stopped before a, a's remainder is unconfirmed: that is a parting too.
    first = parted | unconfirmed
    parted_at = first_saved_time(a.ts, first)
    answered = (a.outcome == CONVERGED) | (a.outcome == NOT_CONVERGED)
    disagree = jnp.any(first) | (answered & (a.outcome != b.outcome))
    outcome = jnp.where(answered & disagree, UNRESOLVED, a.outcome).astype(jnp.int32)
    event_time = jnp.where(outcome == UNRESOLVED, jnp.where(jnp.isnan(parted_at), a.t_end, parted_at), a.event_time)
    return a._replace(
        outcome=outcome,
        event_time=event_time,
        parted_at=parted_at,
        verify_max_diff=jnp.max(diff),
        L_parted_at=_L_parted_at(a, b, both, unconfirmed, cut, sa),
    )


def _L_parted_at(a: Trajectory, b: Trajectory, both, unconfirmed, cut, sa) -> jax.Array:
    """The first saved time where ``a``'s L is not confirmed by ``b``'s to ``lyap_atol +
    verify_L_rtol·|L|`` (or ``b`` did not reach it, or a model took over at ``cut``), s; NaN: never."""
    slack = sa.lyap_atol + sa.verify_L_rtol * jnp.abs(a.L)
    first = (both & ~(jnp.abs(a.L - b.L) <= slack)) | unconfirmed  # a NaN is no agreement
    first = first | (a.valid & (a.ts >= cut))  # L after a model's take-over rests on the model
    return first_saved_time(a.ts, first)


def axis_parted_at(a: Trajectory, b: Trajectory, params: Params, sa, sb) -> jax.Array:
    """Per position axis, the first saved time from which two integrations no longer confirm that axis
    alone: |Δe_k| > ``verify_atol + verify_rtol·|e_k|``, ``a`` saved a state ``b`` did not reach, or the
    mirror model took over (positions are not compared after it), s; shape (3,), ``inf`` where the whole
    run is confirmed. After :func:`verify_trajectories`' ``parted_at`` (the whole position) one axis can
    stay confirmed: in scenario 2 the approach axis y for 30 s after x and z part at the crossing
    (docs/numerics.md, section 5). Pure (jit/vmap-able)."""
    ea, eb, both, unconfirmed, cut = _compared(a, b, params, sa, sb)
    tol = sa.verify_atol + sa.verify_rtol * jnp.abs(ea)
    first = (both[:, None] & ~(jnp.abs(ea - eb) <= tol)) | unconfirmed[:, None]  # a NaN is no agreement
    parted = jnp.where(jnp.any(first, axis=0), a.ts[jnp.argmax(first, axis=0)], jnp.inf)
    return jnp.minimum(parted, jnp.where(jnp.isnan(cut), jnp.inf, cut))


verify_jit = jax.jit(verify_trajectories, static_argnames=("sa", "sb"))
"""Compiled :func:`verify_trajectories` (``sa``, ``sb`` static): what :func:`lbcs_jax.simulate` and
:mod:`lbcs_jax.reproduce` compare two runs with, one compilation per pair of settings."""
