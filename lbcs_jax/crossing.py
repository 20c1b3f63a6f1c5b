"""Through the arrival: an explicit integrator in a Sundman time, with errors measured against the
distance to the target.

Near the target crossing the paper's closed loop (Table 1 gains) has no intrinsic length or time scale
down to ε (docs/numerics.md, "The crossing"): the vertical velocity stays at its bound, the margin
D3 shrinks in proportion to G = ½|e|² + ε², and the lateral motion oscillates at ω ≈ sqrt(γ3 G/D3)/sqrt(G),
about 1.5e3/sqrt(G) rad/s, with an amplitude ∝ sqrt(G). A fixed clock and fixed absolute tolerances
cannot follow that: at 1e-9 m from the crossing the lateral period (3e-12 s) is 200 float64 spacings
of t = 85 s, and the lateral amplitude is below atol = 1e-12 m. This module removes both:

* **Sundman time** s with dt/ds = κ(y) = sqrt(G/(G + g_ref)): the lateral frequency in s stays below
  sqrt(γ3 G/D3)/sqrt(g_ref), the crossing of the ε-ball takes Δs ≈ sqrt(2 g_ref)/umax, and t is carried
  as a state (with compensated summation), so no step is limited by the spacing of floating-point times.
  Far from the target (G ≫ g_ref) s is t.
* **Scale-covariant error control**: the position components are measured against
  ``atol·min(1, σ) + rtol·σ`` with σ = sqrt(2G) (the distance to the target, ≥ √2 ε), the other
  components against ``atol + rtol·|y|`` as usual.

The method is Dormand–Prince 5(4) (FSAL) with an integral step-size controller, in two nested
``lax.while_loop`` (far cheaper per step than diffrax's loop on one trajectory: docs/performance.md).
A step that would pass a save time is shortened to end just past it (the step after it resumes the
controller's size), and the saved state is the cubic Hermite interpolant in s
at the exact save time (t(s) inverted by Newton's method on the same cubic), whose error ∝ θ²(1 − θ)²
nearly vanishes there: saving costs one short step per saved time, not accuracy.

It is explicit: on the stiff δ3 = 1000 start it is stability-bound, which costs little against the
steps a crossing needs to resolve its many lateral periods (docs/numerics.md). Use it through
:func:`lbcs_jax.simulate` with ``solver="sundman_dp5"``; ``"sundman_dp8"`` is the same loop with the
Prince–Dormand 8(7) pair (:data:`DP8`, 13 field evaluations a step), for cross-checks.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import mirror
from .params import Params


class Tableau(NamedTuple):
    """An explicit embedded Runge–Kutta pair whose last stage is its solution (FSAL).

    Attributes:
        name: short name. a: rows 2..S of the lower-triangular stage matrix; the last row holds the
            solution weights, so the last stage is the field at the new state. e: the error weights
            (solution minus embedded, S entries). order: the local order of the error estimate
            (h^order), which the step-size controller's exponent −1/order uses.
    """

    name: str
    a: tuple
    e: tuple
    order: int


def _fsal_error(a_rows, b_embedded):
    return tuple(b - bh for b, bh in zip((*a_rows[-1], 0.0), b_embedded, strict=True))


# Dormand–Prince 5(4) (Hairer, Nørsett & Wanner, Table II.5.2).
_DP5_A = (
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
DP5 = Tableau(
    "dp5",
    _DP5_A,
    _fsal_error(_DP5_A, (5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40)),
    5,
)
"""Dormand–Prince 5(4): 7 stages, 6 new field evaluations per step."""

# Prince & Dormand RK8(7)13M (Prince & Dormand 1981, the rational approximations of their Table 2, as
# used by diffrax's Dopri8), with the 14th, FSAL stage appended: 13 new field evaluations per step.
_DP8_B = (
    14005451 / 335480064, 0.0, 0.0, 0.0, 0.0, -59238493 / 1068277825, 181606767 / 758867731,
    561292985 / 797845732, -1041891430 / 1371343529, 760417239 / 1151165299, 118820643 / 751138087,
    -528747749 / 2220607170, 1 / 4,
)  # fmt: skip
_DP8_A = (
    (1 / 18,),
    (1 / 48, 1 / 16),
    (1 / 32, 0.0, 3 / 32),
    (5 / 16, 0.0, -75 / 64, 75 / 64),
    (3 / 80, 0.0, 0.0, 3 / 16, 3 / 20),
    (29443841 / 614563906, 0.0, 0.0, 77736538 / 692538347, -28693883 / 1125000000, 23124283 / 1800000000),
    (16016141 / 946692911, 0.0, 0.0, 61564180 / 158732637, 22789713 / 633445777, 545815736 / 2771057229,
     -180193667 / 1043307555),
    (39632708 / 573591083, 0.0, 0.0, -433636366 / 683701615, -421739975 / 2616292301, 100302831 / 723423059,
     790204164 / 839813087, 800635310 / 3783071287),
    (246121993 / 1340847787, 0.0, 0.0, -37695042795 / 15268766246, -309121744 / 1061227803,
     -12992083 / 490766935, 6005943493 / 2108947869, 393006217 / 1396673457, 123872331 / 1001029789),
    (-1028468189 / 846180014, 0.0, 0.0, 8478235783 / 508512852, 1311729495 / 1432422823,
     -10304129995 / 1701304382, -48777925059 / 3047939560, 15336726248 / 1032824649,
     -45442868181 / 3398467696, 3065993473 / 597172653),
    (185892177 / 718116043, 0.0, 0.0, -3185094517 / 667107341, -477755414 / 1098053517,
     -703635378 / 230739211, 5731566787 / 1027545527, 5232866602 / 850066563, -4093664535 / 808688257,
     3962137247 / 1805957418, 65686358 / 487910083),
    (403863854 / 491063109, 0.0, 0.0, -5068492393 / 434740067, -411421997 / 543043805,
     652783627 / 914296604, 11173962825 / 925320556, -13158990841 / 6184727034,
     3936647629 / 1978049680, -160528059 / 685178525, 248638103 / 1413531060, 0.0),
    _DP8_B,
)  # fmt: skip
_DP8_B7 = (
    13451932 / 455176623, 0.0, 0.0, 0.0, 0.0, -808719846 / 976000145, 1757004468 / 5645159321,
    656045339 / 265891186, -3867574721 / 1518517206, 465885868 / 322736535, 53011238 / 667516719,
    2 / 45, 0.0, 0.0,
)  # fmt: skip
DP8 = Tableau("dp8", _DP8_A, _fsal_error(_DP8_A, _DP8_B7), 8)
"""Prince–Dormand 8(7): 14 stages (the last FSAL), 13 new field evaluations per step."""

TABLEAUS = {t.name: t for t in (DP5, DP8)}
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 5.0
_AIM_PAST = 1e-3  # an aimed step ends ≈ 0.1 % of itself past the save time

DEFAULT_G_REF = 1.0
"""g_ref of the Sundman clock, m²: the clock slows down inside ≈ sqrt(2 g_ref) = 1.4 m of the target."""

DEFAULT_H0 = 1e-4
"""The first step, s (:func:`solve` and :mod:`lbcs_jax.crossing_lanes`)."""


def _auxiliary(y, params):
    return 0.5 * jnp.sum(y[0:3] ** 2) + params.gains.eps**2  # G of eq. (21) from the error coordinates


def sundman_rate(y: jax.Array, params: Params, *, g_ref=DEFAULT_G_REF) -> jax.Array:
    """dt/ds = sqrt(G/(G + g_ref)) at the barrier state ``y`` (12,); G = ½|e|² + ε² (eq. 21)."""
    G = _auxiliary(y, params)
    return jnp.sqrt(G / (G + g_ref))


def _distance(y, params):
    return jnp.sqrt(2.0 * _auxiliary(y, params))  # sqrt(2G), m


def _error_ratio(err, y0, y1, params, rtol, atol):
    sigma = jnp.minimum(_distance(y0, params), _distance(y1, params))
    mag = jnp.maximum(jnp.abs(y0), jnp.abs(y1))
    scale = atol + rtol * mag
    scale = scale.at[0:3].set(atol * jnp.minimum(1.0, sigma) + rtol * mag[0:3])
    return jnp.sqrt(jnp.mean((err / scale) ** 2))


def _hermite(theta, p0, m0, p1, m1, h):
    t2, t3 = theta * theta, theta * theta * theta
    return (2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + theta) * h * m0 + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * h * m1


def _theta_at(dt_target, dt_step, k0, k1, h):
    """θ ∈ [0, 1] where the cubic Hermite t(θ) − t0 equals ``dt_target`` (Newton from the linear guess)."""

    def newton(_, th):
        th2 = th * th
        p = _hermite(th, 0.0, k0, dt_step, k1, h) - dt_target
        dp = (3 * th2 - 4 * th + 1) * h * k0 + (-6 * th2 + 6 * th) * dt_step + (3 * th2 - 2 * th) * h * k1
        return jnp.clip(th - p / jnp.where(dp > 0, dp, 1.0), 0.0, 1.0)

    return jax.lax.fori_loop(0, 4, newton, jnp.clip(dt_target / dt_step, 0.0, 1.0))


def rk_step(tableau: Tableau, field, y, f, k, h):
    """One step of an FSAL :class:`Tableau` for dz/ds = (κ·F(y), κ) from y with f = κF(y), k = κ.

    Returns:
        (y1, f1, k1, dt, err): the solution, its field and clock rate, the elapsed time t(s+h) − t(s)
        (integrated by the same method) and the embedded error estimate of y (12,).
    """
    ks, kts = [f], [k]
    for row in tableau.a:
        ys = y + h * sum(a * kk for a, kk in zip(row, ks, strict=True) if a != 0.0)  # row s: s entries
        fs, kt = field(ys)
        ks.append(fs)
        kts.append(kt)
    dt = h * sum(a * kk for a, kk in zip(tableau.a[-1], kts, strict=False) if a != 0.0)
    err = h * sum(e * kk for e, kk in zip(tableau.e, ks, strict=True) if e != 0.0)
    return ys, ks[-1], kts[-1], dt, err  # the last stage is the solution (FSAL)


def dp5_step(field, y, f, k, h):
    """One Dormand–Prince 5(4) step (:func:`rk_step` with :data:`DP5`)."""
    return rk_step(DP5, field, y, f, k, h)


def _kahan_add(t, c, dt):
    """Compensated t + dt: t carries ≈ 1e7 increments of down to 1e-16 s without losing them."""
    yk = dt - c
    t1 = t + yk
    return t1, (t1 - t) - yk


def solve(
    y0,
    params: Params,
    form,
    ts,
    *,
    rtol,
    atol,
    max_steps,
    tableau=DP5,
    g_ref=DEFAULT_G_REF,
    h0=DEFAULT_H0,
    mirror_radius=None,
):
    """Integrate the formulation's vector field from ``ts[0]`` to ``ts[-1]`` in Sundman time.

    Args:
        y0: initial internal state (12,) (barrier coordinates: the position components must be the
            error e = position − τ).
        params: :class:`~lbcs_jax.Params`; form: a :class:`~lbcs_jax.formulation.Formulation`.
        ts: save times (n_save,), increasing, s.
        rtol, atol: tolerances (see the module docstring for the position components).
        max_steps: cap on accepted + rejected steps.
        tableau: the Runge–Kutta pair (:data:`DP5`, the default, or :data:`DP8`).
        g_ref: the clock's reference G, m².
        h0: first step in s.
        mirror_radius: ``None`` (default): the full closed loop everywhere. A radius (m, static): the
            mirror model (:mod:`lbcs_jax.mirror`) inside the ball |e| ≤ radius of every vertical
            passage — the lateral state set aside on entry, its channels held at rest inside, its
            time-reversal image put back where the ball is left at the entry distance (a step is
            aimed at that distance, as at a save time).

    Returns:
        ``(ts_saved, ys_saved, t_end, y_end, code, (steps, accepted, rejected), mirrored)`` with
        ``code`` 0 (reached ts[-1]), 1 (max_steps) or 2 (left D(L) or non-finite), ``ts_saved`` inf
        where not reached — the arguments :func:`lbcs_jax.simulate.label_solution` takes — and
        ``mirrored`` ``None`` without the model, else ``(aside, inside, passages)``: the part of L set
        aside at each saved time (n_save,) (0 outside a ball), whether it was inside a ball (n_save,)
        and a :class:`~lbcs_jax.mirror.Passages`.
    """
    n_save = ts.shape[0]
    model = None if mirror_radius is None else _MirrorModel(params, form, mirror_radius)
    field = sundman_field(params, form, g_ref, model)
    step = stepper(field, params, form, ts, tableau, rtol, atol, model)

    # Two loops, so that the hot one carries no save buffers: the inner one steps until an accepted
    # step passes the next save time (or the run ends, or a ball is entered or left); the outer one
    # saves (and switches the model) and starts it again. It takes the steps one loop doing both took
    # (same step counts; states equal to rounding, as XLA contracts the arithmetic differently), at
    # ≈ 3.0 instead of ≈ 4.6 µs a step here once n_save > 5 (the one loop's carry then passed ≈ 512
    # bytes; docs/performance.md).
    def outer_cond(c):
        tally, i = c[1], c[2]
        return (i < n_save) & running(tally, max_steps)

    def outer_body(c):
        z, tally, i, ys_saved, ts_saved, m, rec = c
        inner0 = (z, tally.at[3].set(0), z, z[3], m)
        z, tally, before, h_use, m = jax.lax.while_loop(_stepping(max_steps, model), lambda s: step(s, i), inner0)
        t, tc, k, h, y, f = _unpack(z)
        i_new, ys_saved, ts_saved = jax.lax.cond(
            tally[3] != 0,  # crossed a save time
            lambda: save_from(ts, before, z, h_use, i, ys_saved, ts_saved),
            lambda: (i, ys_saved, ts_saved),
        )
        if model is not None:
            rec = model.record(rec, m, i, i_new)  # the saves just made, before the switch
            y, f, k, m, rec = model.switch(y, f, k, t, m, rec, field, i_new)
            z = _pack(t, tc, k, h, y, f)
        return z, tally, i_new, ys_saved, ts_saved, m, rec

    z0, ys_saved, ts_saved = start_run(y0, field, ts, h0)
    m0, rec0 = ((), ()) if model is None else model.initial(y0, n_save)
    init = (z0, jnp.zeros(4, int), 1, ys_saved, ts_saved, m0, rec0)
    z, tally, i, ys_saved, ts_saved, m, rec = jax.lax.while_loop(outer_cond, outer_body, init)
    acc, rej = tally[0], tally[1]
    t_end, y_end, code = end_of_run(ts, i, tally[2], z[0], z[Y_PART], ys_saved)
    mirrored = None if model is None else model.result(m, rec)
    return ts_saved, ys_saved, t_end, y_end, code, (acc + rej, acc, rej), mirrored


def sundman_field(params, form, g_ref, model=None):
    """The field in Sundman time, ``field(y, inside=False, axis=2) -> (κ·F(y), κ)``; with the mirror
    model the lateral part is held inside a ball (:func:`mirror.freeze_lateral`)."""

    def field(y, inside=False, axis=2):
        k = sundman_rate(y, params, g_ref=g_ref)
        ydot = form.vector_field(y, params)
        return k * (ydot if model is None else mirror.freeze_lateral(ydot, inside, axis)), k

    return field


def start_run(y0, field, ts, h0):
    """A run's first packed floats and its save buffers ((n_save, 12), (n_save,)) holding y0 at ts[0]."""
    f0, k0 = field(y0)
    z0 = _pack(ts[0], 0.0 * ts[0], k0, jnp.asarray(h0, y0.dtype), y0, f0)
    ys_saved = jnp.zeros((ts.shape[0], 12), y0.dtype).at[0].set(y0)
    ts_saved = jnp.full((ts.shape[0],), jnp.inf, ts.dtype).at[0].set(ts[0])
    return z0, ys_saved, ts_saved


def running(tally, max_steps):
    """Steps left and no failure, from tally = (accepted, rejected, code, crossed) (..., 4)."""
    return (tally[..., 0] + tally[..., 1] < max_steps) & (tally[..., 2] == 0)


def save_from(ts, before, z, h_use, i, ys_saved, ts_saved):
    """:func:`_save_until` for the step from the packed ``before`` to ``z``, taken with ``h_use``."""
    t, tc, k, h, y, f = _unpack(z)
    t_lo, tc_lo, k_lo, _, y_lo, f_lo = _unpack(before)
    return _save_until(ts, t_lo, tc_lo, y_lo, f_lo, k_lo, t, y, f, k, h_use, i, ys_saved, ts_saved)


def end_of_run(ts, i, code, t, y, ys_saved):
    """``(t_end, y_end, code)`` of a run whose next save index is ``i``, its tally code ``code`` and its
    state (t, y): t1 and the last saved state with code 0 where every save time was reached, else
    where it stopped with code 2 (left D(L) or non-finite) or 1 (max_steps)."""
    reached = i >= ts.shape[0]
    code = jnp.where(reached, 0, jnp.where(code == 2, 2, 1))
    return jnp.where(reached, ts[-1], t), jnp.where(reached, ys_saved[-1], y), code


def _save_until(ts, t_lo, tc_lo, y_lo, f_lo, k_lo, t_hi, y_hi, f_hi, k_hi, h, i, ys_saved, ts_saved):
    """Save the states at every save time ts[i], … ≤ t_hi inside the step (t_lo, y_lo) → (t_hi, y_hi)
    (cubic Hermite in s, t(s) inverted by Newton's method); returns (next i, ys_saved, ts_saved)."""
    n_save = ts.shape[0]
    dt_step = t_hi - t_lo

    def cond(c):
        i, _, _ = c
        return (i < n_save) & (ts[jnp.minimum(i, n_save - 1)] <= t_hi)

    def body(c):
        i, ys_saved, ts_saved = c
        target = (ts[i] - t_lo) - tc_lo
        th = _theta_at(target, dt_step, k_lo, k_hi, h)
        y = _hermite(th, y_lo, f_lo, y_hi, f_hi, h)
        return i + 1, ys_saved.at[i].set(y), ts_saved.at[i].set(ts[i])

    return jax.lax.while_loop(cond, body, (i, ys_saved, ts_saved))


# sundman_field, start_run, stepper, running, save_from and end_of_run (public) are also the steps of
# lbcs_jax.crossing_lanes, which must stay the same loop sample by sample. The loops carry the
# floats of a step as one vector, z = (t, tc, k, h, y, f), and the integers as one, tally = (accepted,
# rejected, code, crossed): XLA writes every carry entry with a kernel of its own each step, so this way
# one select keeps an accepted step, one add counts it, and one copy keeps its start.
Y_PART, _F = slice(4, 16), slice(16, 28)
"""``Y_PART``: where the packed floats z of a step hold the state y."""


def _pack(t, tc, k, h, y, f):
    return jnp.concatenate([jnp.stack([t, tc, k, h]), y, f])


def _unpack(z):
    return z[0], z[1], z[2], z[3], z[Y_PART], z[_F]


def _stepping(max_steps, model):
    """The inner loop's condition: steps left, no failure, no save time passed, no ball entered or left."""

    def go(s):
        _, tally, _, _, m = s
        on = running(tally, max_steps) & (tally[3] == 0)
        return on if model is None else on & (m.event == 0)

    return go


def _in_domain(y1, r, form, params):
    """y1 finite and inside D(L), and r finite, in one reduction (each is a kernel a step): the margins
    (S1..S3, D1..D6) line up with y1[3:12], and 0·y1 turns a non-finite entry into a NaN."""
    margins = jnp.concatenate([jnp.ones(3, y1.dtype), form.margins(y1, params)]) + 0.0 * y1
    return (jnp.min(margins) > 0) & jnp.isfinite(r)


def stepper(field, params, form, ts, tableau, rtol, atol, model):
    """The attempted-step function of :func:`solve`'s inner loop: ``step(carry, i) -> carry`` with
    carry = (z, tally, before, h_use, m): z and before the packed floats (:func:`_pack`) after and at
    the start of the step, h_use the size it was taken with, tally = (accepted, rejected, code, crossed)."""
    n_save = ts.shape[0]

    def step(c, i):
        z, tally, _, _, m = c
        t, tc, k, h, y, f = _unpack(z)
        inside, axis = (False, 2) if model is None else (m.inside, m.axis)
        # Aim a step that would pass the next save time (or, inside a ball, the exit distance) to end
        # just past it, where the cubic Hermite interpolant's error (∝ θ²(1 − θ)²) vanishes; the
        # controller's h is kept for the step after.
        t_save = ts[jnp.minimum(i, n_save - 1)]  # the next save time
        to_aim = (t_save - t) - tc
        if model is not None:
            to_aim = jnp.minimum(to_aim, model.time_to_exit(y, m))
        aimed = to_aim < k * h
        h_use = jnp.where(aimed, to_aim / k * (1.0 + _AIM_PAST), h)
        y1, f1, k1, dt, err = rk_step(tableau, lambda z: field(z, inside, axis), y, f, k, h_use)
        r = _error_ratio(err, y, y1, params, rtol, atol)
        in_domain = _in_domain(y1, r, form, params)
        ok = (r <= 1.0) & in_domain
        # the usual factor on an error ratio (below 1 after a rejection); the smallest where none is usable
        factor = jnp.where(
            in_domain,
            jnp.clip(_SAFETY * jnp.maximum(r, 1e-10) ** (-1.0 / tableau.order), _MIN_FACTOR, _MAX_FACTOR),
            _MIN_FACTOR,
        )
        t1, tc1 = _kahan_add(t, tc, dt)
        # D(L) is open and the barrier velocities cannot leave it: a step that leaves it (an angle
        # past its bound, a non-finite stage) is retried smaller; only a vanishing step stops (code 2).
        stuck = (~ok) & (h_use * factor < 1e-200)
        h_next = jnp.where(aimed & ok, jnp.maximum(h, h_use), h_use * factor)
        z1 = jnp.where(ok, _pack(t1, tc1, k1, h_next, y1, f1), _pack(t, tc, k, h_next, y, f))
        crossed = ok & (t_save <= t1)  # an accepted step past the next save time
        # the body runs at code = crossed = 0 only, so the tally is a sum (XLA updates it in place)
        tally1 = tally + jnp.stack([ok, ~ok, 2 * stuck, crossed]).astype(tally.dtype)
        if model is not None:
            m = model.detect(m, y, y1, ok)
        return z1, tally1, z, h_use, m  # the step's start and size, to save from

    return step


class _BallState(NamedTuple):
    inside: jax.Array  # bool: the lateral part is set aside
    # the approach axis of the current (or last) ball: always mirror.MODELLED_AXIS, but kept traced — with
    # the constant XLA compiles the field differently, and a run that enters no ball would no longer be
    # bitwise the lateral="full" run (measured; tests/test_mirror_mode.py)
    axis: jax.Array
    lateral: jax.Array  # (12,) the entry's lateral part (zero elsewhere)
    r_in: jax.Array  # entry distance with the lateral part set aside, m
    aside: jax.Array  # the part of L set aside
    c_in: jax.Array  # D_a/G at entry
    i_in: jax.Array  # the next save index at entry
    event: jax.Array  # 0 none, 1 entered, 2 left (in the step just taken)


class _MirrorModel:
    """The ball bookkeeping of :func:`solve` with ``mirror_radius`` (see :mod:`lbcs_jax.mirror`)."""

    def __init__(self, params, form, radius):
        self.params, self.form, self.radius = params, form, radius

    def initial(self, y0, n_save):
        z = jnp.zeros((), y0.dtype)
        i0 = jnp.asarray(0)
        m = _BallState(jnp.asarray(False), jnp.asarray(2), jnp.zeros(12, y0.dtype), z, z, z + 1.0, i0, i0)
        aside, inside = jnp.zeros(n_save, y0.dtype), jnp.zeros(n_save, bool)
        rec = ((aside, inside), jnp.asarray(0), jnp.asarray(jnp.inf, y0.dtype), jnp.asarray(False))
        return m, rec

    def time_to_exit(self, y, m):
        d, rate, _, _ = mirror.approach(y, self.params, self.form)
        moving_out = m.inside & (rate > 0)
        return jnp.where(moving_out, jnp.maximum(m.r_in - d, 0.0) / jnp.where(moving_out, rate, 1.0), jnp.inf)

    def detect(self, m, y, y1, ok):
        d0 = mirror.approach(y, self.params, self.form)[0]
        d1, rate1, axis1, across1 = mirror.approach(y1, self.params, self.form)
        R = self.radius
        enter = ok & ~m.inside & (d0 > R) & (d1 <= R) & mirror.axial(y1, axis1, across1, R, self.params, self.form)
        leave = ok & m.inside & (d1 >= m.r_in) & (rate1 > 0)
        return m._replace(event=jnp.where(enter, 1, jnp.where(leave, 2, 0)))

    def record(self, rec, m, i_lo, i_hi):
        (aside, inside), count, first, asym = rec
        idx = jnp.arange(aside.shape[0])
        now = (idx >= i_lo) & (idx < i_hi) & m.inside
        return (jnp.where(now, m.aside, aside), inside | now), count, first, asym

    def switch(self, y, f, k, t, m, rec, field, i_next):
        p, form = self.params, self.form
        n_save = rec[0][0].shape[0]

        def apply():
            axis = jnp.where(m.event == 1, mirror.approach(y, p, form)[2], m.axis)
            y_in, lateral, aside, c_in = mirror.set_aside(y, axis, p, form)
            # a wide lateral swing can cross the axis as the ball is entered: declined (the full loop goes on)
            narrow = mirror.across_amplitude(y, aside, p, form) <= mirror.APPROACH_RTOL * self.radius
            enter, leave = (m.event == 1) & narrow, m.event == 2
            axis = jnp.where(enter, axis, m.axis)
            d = mirror.approach(y_in, p, form)[0]  # left at this distance: G as at entry once put back
            y_out, carried = mirror.put_back(y, m.lateral, m.aside, p, form)
            y2 = jnp.where(enter, y_in, jnp.where(leave, y_out, y))
            f2, k2 = field(y2, enter, axis)
            m2 = _BallState(
                enter | (m.inside & ~leave),
                axis,
                jnp.where(enter, lateral, m.lateral),
                jnp.where(enter, d, m.r_in),
                jnp.where(enter, aside, 0.0),
                jnp.where(enter, c_in, m.c_in),
                jnp.where(enter, i_next, m.i_in),
                jnp.asarray(0),
            )
            (aside_saved, inside_saved), count, first, asym = rec
            c_out = mirror.d_over_g(y, m.axis, p, form)
            # the premise, and the energy put back (a secant that did not converge is no model of it)
            asym = asym | (leave & ((jnp.abs(c_out / m.c_in - 1.0) > mirror.PREMISE_RTOL) | ~carried))
            # a ball passed between two saved times marks the first saved time after it
            between = leave & (i_next == m.i_in)
            j = jnp.minimum(i_next, n_save - 1)
            inside_saved = inside_saved.at[j].set(inside_saved[j] | between)
            first = jnp.where(enter, jnp.minimum(first, t), first)
            return y2, f2, k2, m2, ((aside_saved, inside_saved), count + enter, first, asym)

        # nothing to switch once the last save time is reached (that step may pass a ball's edge)
        go = (m.event != 0) & (i_next < n_save)
        return jax.lax.cond(go, apply, lambda: (y, f, k, m._replace(event=jnp.asarray(0)), rec))

    def result(self, m, rec):
        (aside, inside), count, first, asym = rec
        # nothing is switched after the last save (switch), so m.inside is also the status of the last saved
        # state where t1 was reached; inside[-1] is not: it also marks a ball passed between the last saves
        return aside, inside, mirror.Passages(count, first, asym, m.inside)
