"""Persistent-lane ensemble integration: a fixed number of lanes, each refilled with the next
sample as soon as its integration ends.

A vmapped ``diffeqsolve`` steps every sample of a batch until the slowest one reaches t1: where
step counts vary between samples, as on the benign benchmark workload, most lanes idle most of the
time. :func:`lane_solve` runs ``lanes`` integrations at once in one
device-side ``lax.while_loop`` built on diffrax's step API (``solver.step``,
``PIDController.adapt_step_size``, ``solver.interpolation_cls``). Each lane writes its save grid
into per-sample buffers as it reaches the grid times; a lane whose sample is done writes its final
state, result and step counts and takes the next unstarted sample. It reproduces the book-keeping of
diffrax's own loop (``_integrate.py``) for the options :func:`~lbcs_jax.simulate_batchable` uses: a
NaN error estimate rejects the step, a next step within 100 ulp of t1 is clipped to t1, a failed
solver step counts only if accepted, the stop condition is checked at t0 and after every step
(``event_occurred``), the grid is interpolated on accepted steps, and the loop stops at
``max_steps`` steps (``max_steps_reached``); with one lane and diffrax's own step
(``unrolled=False``; implicit solvers always) the step counts and end state are those of a vmapped
``diffeqsolve``, bitwise (tests/test_lanes.py: Tsit5, Kvaerno5). The labels and checks are
then computed for all samples at once by :func:`~lbcs_jax.simulate.label_solution`, the same
function ``simulate`` uses. Forward only: not for differentiation.

Explicit solvers (Tsit5, Dopri5, Dopri8) step with :func:`unrolled_erk_step` by default: the
solver's own Butcher tableau with its coefficients as constants and the stages unrolled. It computes
the same step as ``solver.step`` up to rounding (tests/test_lanes.py) and is faster per lane-step on
CPU than diffrax's loop over the stages (benchmarks/lane_step.py, benchmarks/lane_step.json);
Dopri8's stage states are computed once behind :func:`stage_boundary`. ``unrolled=False`` uses
``solver.step`` itself.
"""

from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp

from .formulation import FORMULATIONS
from .integrators import diffrax_integrator, stop_condition, vector_field
from .outcomes import EVENT_OCCURRED, MAX_STEPS_REACHED, SUCCESSFUL, result_code
from .params import Params
from .trajectory import Trajectory, label_solution

FIRST_STEP = 0.01
r"""The first step a ``diffeqsolve`` with ``dt0=None`` and a ``PIDController`` proposes, s: diffrax wraps
the terms for the direction of time, and its initial-step heuristic is for bare ``ODETerm``\ s only
(tests/test_reprs.py pins it against ``diffeqsolve``)."""


class _Lane(NamedTuple):
    t: jax.Array  # start of the next step
    tnext: jax.Array  # its proposed end
    y: jax.Array
    solver_state: object
    controller_state: object
    result: jax.Array  # diffrax RESULTS code
    num_steps: jax.Array
    num_accepted: jax.Array
    num_rejected: jax.Array
    grid_index: jax.Array  # next save time to fill
    sample: jax.Array  # sample index; >= n_valid: idle
    params: Params


def unrolled_erk_step(tableau: diffrax.ButcherTableau, vector_field):
    """One explicit Runge–Kutta step of an FSAL, SSAL tableau with the stages unrolled (pure).

    The coefficients enter as Python floats and zero ones are skipped, so XLA sees one straight
    line of element-wise work instead of diffrax's loop over stages with a tableau row gathered and
    contracted at each stage (on CPU, for a 12-state system, about as costly as the stage's
    right-hand side).

    Args:
        tableau: a diffrax ``ButcherTableau`` with ``fsal`` and ``ssal`` (Tsit5, Dopri5, Dopri8).
        vector_field: ``(t, y, args) -> ẏ``.

    Returns:
        ``step(t0, t1, y0, f0, args, zero=None) -> (y1, y_error, ks, f1)``: ``f0`` = ẏ at (t0, y0);
        ``ks`` (stages, *y.shape) are the stage increments h·f_i that diffrax's dense interpolations
        take (``dict(y0=y0, y1=y1, k=ks)``); ``f1`` = ẏ at (t1, y1), the next step's ``f0``. ``zero``:
        a scalar 0.0 that XLA cannot fold and that is the same for every lane (under vmap, not
        batched); with it each stage state is computed once (:func:`stage_boundary`), the same values.
    """
    if not (tableau.fsal and tableau.ssal) or tableau.a_diagonal is not None:
        raise ValueError("unrolled_erk_step needs an explicit FSAL, SSAL tableau")
    c = [float(v) for v in tableau.c]
    a = [[float(v) for v in row] for row in tableau.a_lower]
    b_error = [float(v) for v in tableau.b_error]

    def combine(coefs, ks):
        terms = [cf * k for cf, k in zip(coefs, ks, strict=True) if cf != 0.0]
        return sum(terms[1:], terms[0]) if terms else jnp.zeros_like(ks[0])

    def step(t0, t1, y0, f0, args, zero=None):
        h = t1 - t0
        ks = [h * f0]
        for ci, ai in zip(c, a, strict=True):
            yi = y0 + combine(ai, ks)
            if zero is not None:
                yi = stage_boundary(yi, zero)
            fi = vector_field(t1 if ci == 1.0 else t0 + ci * h, yi, args)  # diffrax: c = 1 is t1 exactly
            ks.append(h * fi)
        # SSAL: the last stage is the solution, and its ẏ is the next step's first stage.
        return yi, combine(b_error, ks), jnp.stack(ks), fi

    return step


def stage_boundary(y, zero):
    """``y`` unchanged (bitwise: y + 0.0 for every y but −0.0, which becomes +0.0), computed once.

    Why: XLA:CPU copies the stage combination y0 + Σ a_ij k_j into every kernel of the field that
    reads it (Dopri8's later stages have up to 12 terms, and the field has 8 kernels per stage); a
    reduction ends a kernel, so ``sum(stack([y, zero]))`` is written to memory once and read from
    there: fewer instructions in the lane loop's kernels and a faster lane-step, the same steps and
    states (docs/performance.md, "Where the speed comes from"). ``zero`` must be a 0.0 XLA cannot fold and the same for
    all lanes: a zero that differs per lane is fused away again under vmap.
    """
    return jnp.sum(jnp.stack([y, jnp.broadcast_to(zero, y.shape)]), axis=0)


def _where(mask, a, b):
    """Per-lane select on pytrees whose leaves have a leading lane axis."""
    return jax.tree_util.tree_map(lambda u, v: jnp.where(mask.reshape((-1,) + (1,) * (u.ndim - 1)), u, v), a, b)


def _lane_stepper(x0s, params_batch: Params, t1, s, unrolled: bool):
    """The per-lane operations of :func:`lane_solve` on one sample's lane (vmap them).

    Returns:
        ``(start, step, interpolate, ts)``: ``start(i)`` → a fresh :class:`_Lane` on sample i;
        ``step(lane, zero)`` → ``(lane, keep, dense)``, one attempted step with diffrax's book-keeping
        (``zero``: see :func:`unrolled_erk_step`; unused by diffrax's own steps);
        ``interpolate(ta, tb, dense, t)`` → the state at t inside an accepted step; ``ts`` the save
        grid (n_save,).
    """
    form = FORMULATIONS[s.formulation]
    n = x0s.shape[0]
    term = diffrax.ODETerm(vector_field)
    integrator = diffrax_integrator(s)
    solver = integrator.make_solver(s)
    ctrl = integrator.make_controller(s).wrap(1)
    order = solver.error_order(term)
    erk = None
    if unrolled and isinstance(solver, diffrax.AbstractERK) and solver.tableau.fsal and solver.tableau.ssal:
        erk = unrolled_erk_step(solver.tableau, vector_field)  # others: solver.step
    # Stage boundaries pay where the stage combinations are long: Dopri8 (12 stages) 1.23-1.31x per
    # lane-step, Tsit5 (6) 0.97x (docs/performance.md); Dopri5 (7) unmeasured, left without.
    boundaries = erk is not None and len(solver.tableau.c) > 7
    t0 = jnp.zeros((), jnp.float64)
    ts = jnp.linspace(t0, t1, s.n_save)
    clip_floor = t1
    for _ in range(100):  # diffrax: a next step ending within 100 ulp of t1 is clipped to t1
        clip_floor = jnp.nextafter(clip_floor, -jnp.inf)

    def start(i):
        j = jnp.minimum(i, n - 1)
        p = jax.tree_util.tree_map(lambda a: a[j], params_batch)
        args = (p, form)
        y0 = form.to_internal(x0s[j], p)
        # diffeqsolve wraps its terms for the direction of time, and for a term that is not a bare
        # ODETerm the controller starts with its fixed first step, FIRST_STEP, not its heuristic: start so
        # too (with direction +1 the wrapping changes no other value; tests/test_lanes.py: bitwise).
        tnext, cs = ctrl.init(term, t0, t1, y0, FIRST_STEP, args, solver.func, order)
        tnext = jnp.minimum(tnext, t1)
        # The unrolled step's state is ẏ(t0) itself (diffrax's FSAL state computes it lazily).
        ss = vector_field(t0, y0, args) if erk else solver.init(term, t0, tnext, y0, args)
        zero = jnp.zeros((), jnp.int32)
        # diffeqsolve checks the stop condition at t0 too: such a run takes no step.
        res = jnp.where(stop_condition(t0, y0, args), EVENT_OCCURRED, SUCCESSFUL).astype(jnp.int32)
        return _Lane(t0, tnext, y0, ss, cs, res, zero, zero, zero, zero, jnp.asarray(i), p)

    def step(lane: _Lane, zero):
        args = (lane.params, form)
        if erk:
            y1, err, ks, ss1 = erk(lane.t, lane.tnext, lane.y, lane.solver_state, args, zero if boundaries else None)
            dense, sres = dict(y0=lane.y, y1=y1, k=ks), diffrax.RESULTS.successful
        else:
            y1, err, dense, ss1, sres = solver.step(term, lane.t, lane.tnext, lane.y, args, lane.solver_state, False)
        err = jax.tree_util.tree_map(lambda e: jnp.where(jnp.isnan(e), jnp.inf, e), err)
        keep, tprev, tnext, _, cs, cres = ctrl.adapt_step_size(
            lane.t, lane.tnext, lane.y, y1, args, err, order, lane.controller_state
        )
        tprev = jnp.minimum(tprev, t1)
        tnext = jnp.where(tnext > clip_floor, jnp.where(keep, t1, tprev + 0.5 * (t1 - tprev)), tnext)
        y = jnp.where(keep, y1, lane.y)
        ss = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), ss1, lane.solver_state)
        sres = jnp.where(keep, result_code(sres), SUCCESSFUL)
        res = jnp.where(lane.result == SUCCESSFUL, sres, lane.result)
        res = jnp.where(res == SUCCESSFUL, result_code(cres), res)
        res = jnp.where(stop_condition(tprev, y, args), EVENT_OCCURRED, res)
        new = lane._replace(
            t=tprev,
            tnext=tnext,
            y=y,
            solver_state=ss,
            controller_state=cs,
            result=res.astype(jnp.int32),
            num_steps=lane.num_steps + 1,
            num_accepted=lane.num_accepted + keep,
            num_rejected=lane.num_rejected + ~keep,
        )
        return new, keep, dense

    def interpolate(ta, tb, dense, t):
        return solver.interpolation_cls(t0=ta, t1=tb, **dense).evaluate(t)

    return start, step, interpolate, ts


def _mirror_idle(lane: _Lane, n_valid) -> _Lane:
    """An idle lane (sample ≥ n_valid) becomes a copy of the first active lane, its sample kept.

    An idle lane still computes (vmap), so it copies an active lane and then steps exactly as that
    twin does: some solver branches are decided over all lanes at once (the FSAL first-stage
    evaluation), and a stale idle lane would keep forcing them (final states moved by rounding with
    Kvaerno5). Its results are never written.
    """
    active = lane.sample < n_valid
    twin = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[jnp.argmax(active)], a.shape), lane)
    return _where(active, lane, twin)._replace(sample=lane.sample)


def _save_needed(gi, keep, tnext, ts):
    """Lanes whose accepted step [t, tnext] holds their next save time ``ts[gi]``."""
    n_save = ts.shape[0]
    return keep & (gi < n_save) & (ts[jnp.minimum(gi, n_save - 1)] <= tnext)


def _running(lane: _Lane, t1):
    """Lanes still integrating: before t1 and without a stop, failure or event."""
    return (lane.t < t1) & (lane.result == SUCCESSFUL)


def _save_grid(before: _Lane, lane: _Lane, keep, dense, out: dict, ts, interp_v, idle: int):
    """Write the save-grid times inside each accepted step [before.t, before.tnext] (diffrax's
    ``SaveAt(ts)`` loop) into ``out["ts"]``, ``out["ys"]``; returns ``(lane, out)`` with the lanes'
    ``grid_index`` advanced. Rows of lanes with nothing to save go to the scratch row ``idle``."""

    def save_needed(gi):
        return _save_needed(gi, keep, before.tnext, ts)

    def save_body(sc):
        gi, ts_o, ys_o = sc
        need = save_needed(gi)
        g = jnp.minimum(gi, ts.shape[0] - 1)
        yg = interp_v(before.t, before.tnext, dense, ts[g])
        row = jnp.where(need, lane.sample, idle)
        return gi + need, ts_o.at[row, g].set(ts[g]), ys_o.at[row, g].set(yg)

    gi, ts_o, ys_o = jax.lax.while_loop(
        lambda sc: jnp.any(save_needed(sc[0])), save_body, (lane.grid_index, out["ts"], out["ys"])
    )
    return lane._replace(grid_index=gi), dict(out, ts=ts_o, ys=ys_o)


def _record_finished(lane: _Lane, running, done, out: dict, idle: int):
    """Write the end state, result and step counts of the ``done`` lanes (their sample just
    finished; ``running``: still integrating, i.e. stopped by max_steps); returns ``out``."""
    result = jnp.where(running, MAX_STEPS_REACHED, lane.result)  # only read where done
    row = jnp.where(done, lane.sample, idle)
    out = dict(
        out,
        t_end=out["t_end"].at[row].set(lane.t),
        y_end=out["y_end"].at[row].set(lane.y),
        result=out["result"].at[row].set(result),
        stats=out["stats"].at[row].set(jnp.stack([lane.num_steps, lane.num_accepted, lane.num_rejected], -1)),
    )
    return out


def idle_beyond(lane: _Lane, n_valid, idle: int) -> _Lane:
    """Lanes whose sample is ≥ ``n_valid`` (padding, or none left) marked ``idle`` and mirrored."""
    return _mirror_idle(lane._replace(sample=jnp.where(lane.sample < n_valid, lane.sample, idle)), n_valid)


def refill(lane: _Lane, ptr, done, start_v, n_valid, idle: int):
    """Start the next unstarted samples (from ``ptr``) on the ``done`` lanes; lanes left without
    a sample go idle. Returns ``(lane, ptr)``."""
    nxt = ptr + jnp.cumsum(done) - 1
    takes = done & (nxt < n_valid)
    lane = _where(takes, start_v(jnp.where(takes, nxt, 0)), lane)
    lane = lane._replace(sample=jnp.where(takes, nxt, jnp.where(done, idle, lane.sample)))
    return _mirror_idle(lane, n_valid), ptr + jnp.sum(done)


def lane_solve(
    x0s, params_batch: Params, t1, settings, *, lanes: int = 16, n_valid=None, unrolled: bool = True
) -> Trajectory:
    """Integrate every sample from t = 0 to ``t1``, ``lanes`` at a time, and label each (pure, jit-able).

    Args:
        x0s: initial states (n, 12), natural coordinates, inside D(L).
        params_batch: :class:`~lbcs_jax.Params` with a leading axis n on every leaf.
        t1: horizon, s (scalar > 0; may be traced).
        settings: :class:`~lbcs_jax.Settings` (static).
        lanes: integrations at once (static); at most n are used.
        n_valid: integrate only the first ``n_valid`` samples (may be traced; default n); the rows
            after it are padding: never integrated, labelled ``nonfinite`` (``t_end`` NaN).
        unrolled: explicit FSAL solvers (all explicit ones in ``SOLVERS``) step with
            :func:`unrolled_erk_step` (static; default); False: with diffrax's ``solver.step``.
            Implicit solvers always use ``solver.step``.

    Returns:
        :class:`~lbcs_jax.Trajectory` with a leading axis n, as ``jax.vmap(simulate_batchable)``
        would give (``parted_at``, ``verify_max_diff`` NaN).
    """
    s = settings
    n = x0s.shape[0]
    lanes = max(1, min(int(lanes), n))
    n_valid = n if n_valid is None else jnp.clip(n_valid, 0, n)  # more than n would never end
    t1 = jnp.asarray(t1, jnp.float64)
    start, step, interpolate, ts = _lane_stepper(x0s, params_batch, t1, s, unrolled)
    start_v, step_v, interp_v = jax.vmap(start), jax.vmap(step, (0, None)), jax.vmap(interpolate)
    idle = n  # buffer row that idle and padding lanes write to

    def body(c):
        lane, ptr, out = c
        active = lane.sample < n_valid
        # A lane stopped at its start (stop condition at t0) takes no step; idle lanes step as their
        # twin does (_mirror_idle).
        moving = _running(lane, t1)
        # 0·ptr: a zero from the loop carry, shared by the lanes, that XLA cannot fold (stage_boundary)
        new, keep, dense = step_v(lane, 0.0 * ptr)
        before, lane = lane, _where(moving, new, lane)
        # Saving and finishing only on the steps that need them, behind conditionals: the buffers'
        # scatters then cost nothing on the other steps (1.03-1.09x per lane-step, bitwise the same)
        saving = keep & active & moving
        lane, out = jax.lax.cond(
            jnp.any(_save_needed(lane.grid_index, saving, before.tnext, ts)),
            lambda a: _save_grid(before, a[0], saving, dense, a[1], ts, interp_v, idle),
            lambda a: a,
            (lane, out),
        )
        running = _running(lane, t1)
        done = active & (~running | (lane.num_steps >= s.max_steps))

        def finish(a):
            lane, ptr, out = a
            out = _record_finished(lane, running, done, out, idle)
            return (*refill(lane, ptr, done, start_v, n_valid, idle), out)

        return jax.lax.cond(jnp.any(done), finish, lambda a: a, (lane, ptr, out))

    out = {
        "ts": jnp.full((n + 1, s.n_save), jnp.inf),
        "ys": jnp.full((n + 1, s.n_save, 12), jnp.inf),
        "t_end": jnp.full(n + 1, jnp.nan),  # NaN: padding rows are labelled nonfinite
        "y_end": jnp.zeros((n + 1, 12)),
        "result": jnp.zeros(n + 1, jnp.int32),
        "stats": jnp.zeros((n + 1, 3), jnp.int32),
    }
    first = start_v(jnp.arange(lanes))
    # Padding samples (>= n_valid) never start: their rows keep t_end = NaN and an empty grid.
    first = idle_beyond(first, n_valid, idle)
    _, _, out = jax.lax.while_loop(lambda c: jnp.any(c[0].sample < n_valid), body, (first, jnp.asarray(lanes), out))
    out = {k: v[:n] for k, v in out.items()}
    st = out["stats"]
    label = jax.vmap(label_solution, (None, 0, 0, 0, 0, 0, 0, 0, None))
    return label(
        ts,
        out["ts"],
        out["ys"],
        out["t_end"],
        out["y_end"],
        out["result"],
        (st[:, 0], st[:, 1], st[:, 2]),
        params_batch,
        s,
    )
