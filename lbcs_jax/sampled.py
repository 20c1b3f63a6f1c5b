"""The controller as it would fly: sampled-data control, rotor limits, model mismatch, disturbances.

:func:`simulate_implemented` runs eq. (30) under an :class:`~lbcs_jax.implementation.Implementation`:

1. at each sample time t_k = k/f the state is measured (plus seeded noise) and eq. (30)
   (:func:`lbcs_jax.controller.controls`, the controller's own parameters) is evaluated on it;
2. a command that eq. (30) leaves undefined — U1x, U1y at a level attitude (their direction factors
   vanish, :func:`~lbcs_jax.controller.controls_defined`), or all six where the *measured* state lies
   outside D(L) — is replaced by the last finite command of that input (0 before the first one): the
   rule of docs/paper-notes.md ("The implemented loop");
3. the command is held over the period (zero-order hold), or over the next one with
   ``delay_periods = 1``, and passes through eq. (4) and the rotor limits (:func:`lbcs_jax.rotors.deliver`)
   when ``thrust_to_weight`` is given;
4. the plant, eq. (6) with the mismatched parameters and the wind and gust force added to the
   translational equations, is integrated over the period by a fixed-step explicit Runge–Kutta method
   (:data:`DEFAULT_METHOD`, :data:`DEFAULT_SUBSTEPS` substeps, chosen by measurement:
   ``benchmarks/sampled_integrator.py`` and ``benchmarks/sampled_integrator.json``).

Leaving D(L) is a physical event here, not a numerical failure: the first substep whose end lies
outside D(L) marks a violation, with the crossing time (linear interpolation of the crossed margin over
that substep), the constraint by name (:data:`CONSTRAINT_NAMES`) and the excess |state| − bound. The
plant runs on under the held input to the end of that period — nothing can change the input before the
next sample — and the run stops there: eq. (30) is undefined outside D(L). ``violation_excess`` is the
largest excess of that constraint over the substep ends up to the stop.

With ``Implementation()`` (the ideal loop) :func:`simulate_implemented` is :func:`lbcs_jax.simulate`.
"""

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._precision import as_f64, require_x64
from .controller import controls
from .implementation import GUST_COMPONENTS, Implementation
from .lyapunov import domain_margins, lyapunov
from .model import plant
from .params import Params, validate_params, validate_state
from .rotors import deliver, omega_max_squared
from .simulate import OUTCOMES, Settings, run_settings, simulate

IMPLEMENTED_OUTCOMES = OUTCOMES + ("violated",)
"""Labels of :class:`ImplementedRun` (``outcome`` indexes it): :data:`lbcs_jax.simulate.OUTCOMES`, whose
indices are kept (the ideal loop delegates to :func:`lbcs_jax.simulate`), and ``violated``. A sampled run
ends ``nonfinite``, ``violated``, ``converged`` or ``not_converged`` (the settled-set rule of
:class:`~lbcs_jax.Settings`)."""
CONVERGED, NOT_CONVERGED, NONFINITE = (OUTCOMES.index(k) for k in ("converged", "not_converged", "nonfinite"))
VIOLATED = IMPLEMENTED_OUTCOMES.index("violated")

CONSTRAINT_NAMES = ("phi", "theta", "psi", "v", "w", "u", "q", "p", "r")
"""The bounds of D(L), indexed by ``violation_constraint``: the angle bounds φmax, θmax, ψmax and the
velocity bounds vmax, wmax, umax, qmax, pmax, rmax (eqs. 11–19)."""

_TABLEAUS = {
    "euler": ((), (1.0,), ()),
    "midpoint": (((0.5,),), (0.0, 1.0), (0.5,)),
    "rk4": (((0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)), (1 / 6, 1 / 3, 1 / 3, 1 / 6), (0.5, 0.5, 1.0)),
}
METHODS = tuple(_TABLEAUS)
"""Fixed-step explicit Runge–Kutta methods for the plant between samples: (a rows, b, c)."""
DEFAULT_METHOD = "rk4"
DEFAULT_SUBSTEPS = 1
"""Steps of :data:`DEFAULT_METHOD` per control period, chosen by measurement against 64 substeps
(``benchmarks/sampled_integrator.py``, ``benchmarks/sampled_integrator.json``)."""


class ImplementedRun(NamedTuple):
    """Result of :func:`simulate_implemented`; every field an array (batched under ``vmap``).

    Attributes:
        ts: saved times (n,), s; NaN after the stop. A sampled run saves at sample times.
        xs: saved true states (n, 12), eq. (5) order; NaN after the stop.
        L: L of eq. (20) at the saved states (n,) (controller's parameters); NaN outside D(L).
        valid: which saved entries were reached (n,), bool.
        outcome: index into :data:`IMPLEMENTED_OUTCOMES`, int.
        t_end: time of the stop (t1 when the run reached it), s.
        x_end: true state at ``t_end`` (12,).
        final_distance: |position − τ| at ``t_end``, m.
        violation_time: first crossing of a bound of D(L) (interpolated within the substep), s; NaN: none.
        violation_constraint: index into :data:`CONSTRAINT_NAMES` of the first bound crossed; −1: none.
        violation_excess: largest |state| − bound of that constraint up to the stop (rad or m/s, rad/s).
        saturation_fraction: fraction of the control periods in which some rotor was clipped.
        rotor_saturation: per rotor, the fraction of periods in which it was clipped, (4,).
        max_omega2: per rotor, the largest delivered Ω_i² (rad²/s²), (4,); NaN without rotor limits.
        n_samples: number of controller samples taken.
        n_held: number of samples at which some input was undefined and its last finite value held.
        max_L_rise: largest rise of L above its running minimum over the saved times (information:
            under disturbances and sampling eq. (29) no longer holds).
        min_margin: smallest of S1..S3, D1..D6 over the saved times.
    """

    ts: jax.Array
    xs: jax.Array
    L: jax.Array
    valid: jax.Array
    outcome: jax.Array
    t_end: jax.Array
    x_end: jax.Array
    final_distance: jax.Array
    violation_time: jax.Array
    violation_constraint: jax.Array
    violation_excess: jax.Array
    saturation_fraction: jax.Array
    rotor_saturation: jax.Array
    max_omega2: jax.Array
    n_samples: jax.Array
    n_held: jax.Array
    max_L_rise: jax.Array
    min_margin: jax.Array

    @property
    def label(self):
        """Outcome as a string (a numpy array of strings for a batch)."""
        o = np.asarray(self.outcome)
        if o.ndim == 0:
            return IMPLEMENTED_OUTCOMES[int(o)]
        return np.asarray(IMPLEMENTED_OUTCOMES, dtype=object)[o]

    @property
    def violation(self):
        """``None``, or ``(time s, constraint name, excess)`` of an unbatched run's violation."""
        c = int(np.asarray(self.violation_constraint))
        if c < 0:
            return None
        return float(self.violation_time), CONSTRAINT_NAMES[c], float(self.violation_excess)

    def __repr__(self) -> str:
        try:
            o = np.asarray(self.outcome)
            if o.ndim == 0:
                v = self.violation
                extra = f", {v[1]} bound crossed at {v[0]:g} s by {v[2]:.3g}" if v else ""
                sat = float(self.saturation_fraction)
                sat_s = f", rotors saturated {sat:.1%} of periods" if sat > 0 else ""
                return f"ImplementedRun({self.label}, t_end={float(self.t_end):g} s{extra}{sat_s})"
            counts = np.bincount(o.ravel(), minlength=len(IMPLEMENTED_OUTCOMES))
            labels = ", ".join(f"{c} {k}" for k, c in zip(IMPLEMENTED_OUTCOMES, counts, strict=True) if c)
            return f"ImplementedRun(batch of {o.shape[0] if o.ndim == 1 else o.shape}: {labels})"
        except Exception:  # traced fields
            return "ImplementedRun(traced)"


def plant_params(params: Params, imp: Implementation) -> Params:
    """The plant's parameters: the controller's ``params`` with m, I_x, I_y, I_z, l, κ scaled by the
    implementation's mismatch factors (eq. 6's constants of the vehicle as it is)."""
    ph = params.physical
    f = imp.inertia_factor
    return params._replace(
        physical=ph._replace(
            m=ph.m * imp.m_factor,
            Ix=ph.Ix * f[..., 0],
            Iy=ph.Iy * f[..., 1],
            Iz=ph.Iz * f[..., 2],
            l=ph.l * imp.l_factor,
            kappa=ph.kappa * imp.kappa_factor,
        )
    )


def _keys(imp: Implementation):
    key = jax.random.PRNGKey(jnp.asarray(imp.seed, jnp.uint32))
    return jax.random.split(key)


def gust_parameters(imp: Implementation):
    """The seeded gust sinusoids: amplitudes (3, K) N, frequencies (3, K) Hz in (0, bandwidth],
    phases (3, K) rad, K = :data:`~lbcs_jax.implementation.GUST_COMPONENTS`; rms per axis = amplitude."""
    kg, _ = _keys(imp)
    kf, kp = jax.random.split(kg)
    n = GUST_COMPONENTS
    freq = (1.0 - jax.random.uniform(kf, (3, n), jnp.float64)) * imp.gust_bandwidth_hz
    phase = 2.0 * jnp.pi * jax.random.uniform(kp, (3, n), jnp.float64)
    amp = jnp.full((3, n), 1.0) * imp.gust_amplitude * math.sqrt(2.0 / n)
    return amp, freq, phase


def gust_force(t, gusts) -> jax.Array:
    """Gust force at time ``t`` (s), earth frame, N, shape (3,): Σ_k A_k sin(2π f_k t + φ_k) per axis."""
    amp, freq, phase = gusts
    return jnp.sum(amp * jnp.sin(2.0 * jnp.pi * freq * t + phase), axis=-1)


def _held_rhs(t, x, U, pp: Params, wind, gusts, use_gusts: bool):
    """ẋ of eq. (6) under the held input U (6,) with the external force wind + gust(t) (N)."""
    force = wind + gust_force(t, gusts) if use_gusts else wind
    dx = plant(x, U, pp)
    return dx.at[6:9].add(force / pp.physical.m)


def _rk_step(f, t, x, h, method: str):
    a, b, c = _TABLEAUS[method]
    ks = [f(t, x)]
    for row, ci in zip(a, c, strict=True):
        xi = x + h * sum(aij * k for aij, k in zip(row, ks, strict=False) if aij != 0.0)
        ks.append(f(t + ci * h, xi))
    return x + h * sum(bi * k for bi, k in zip(b, ks, strict=True) if bi != 0.0)


def _bounds(params: Params):
    return jnp.concatenate([params.limits.angle_max, params.limits.vel_max])


def _excess(x, bounds):
    """|angle or velocity| − bound, (9,): > 0 outside D(L)."""
    return jnp.abs(x[3:12]) - bounds


def _sample_state(x, k, imp: Implementation, key_noise, noisy: bool = True):
    """The measured state at sample k: the true state plus seeded Gaussian noise of ``noise_std``; the true
    state itself when the run is known to be noise-free (``noisy`` False, static: the draw is left out of
    the program, where it is most of a period's cost)."""
    if not noisy:
        return x
    return x + imp.noise_std * jax.random.normal(jax.random.fold_in(key_noise, k), (12,), jnp.float64)


def is_noisy(implementation: Implementation) -> bool:
    """Whether any sampled-state noise of ``implementation`` (batched or not, concrete) is nonzero: the
    ``noisy`` switch of :func:`simulate_implemented_batchable` that :func:`simulate_implemented` and the
    sampled-data sweeps set."""
    return bool(np.any(np.asarray(implementation.noise_std) != 0))


def _command(x_meas, U_last, params: Params):
    """Eq. (30) at the measured state; undefined entries (or all, outside D(L)) replaced by ``U_last``.

    Returns (U (6,), whether some entry was held)."""
    U = controls(x_meas, params)
    ok = jnp.isfinite(U) & jnp.all(domain_margins(x_meas, params) > 0)
    return jnp.where(ok, U, U_last), ~jnp.all(ok)


def _input_for_rhs(U_held, x_sampled, x_now):
    """The input the plant sees between samples: the held one (zero-order hold). ``x_sampled`` and
    ``x_now`` are there so that a test can plant the bug of evaluating at the current state."""
    return U_held


class _Carry(NamedTuple):
    x: jax.Array
    U_last: jax.Array
    U_prev: jax.Array
    stopped: jax.Array
    viol_t: jax.Array
    viol_c: jax.Array
    viol_ex: jax.Array
    t_end: jax.Array
    n_sat: jax.Array
    n_rotor_sat: jax.Array
    max_w2: jax.Array
    n_samples: jax.Array
    n_held: jax.Array


def _period(carry: _Carry, k, *, params, pp, imp, dt, t1, keys, gusts, omax2, kF, kM, static):
    method, substeps, limited, use_gusts, noisy = static
    t_k = k * dt
    h = jnp.clip(t1 - t_k, 0.0, dt)
    active = (h > 0) & ~carry.stopped
    x_meas = _sample_state(carry.x, k, imp, keys[1], noisy)
    U_cmd, held = _command(x_meas, carry.U_last, params)
    U_apply = jnp.where((imp.delay_periods == 1) & (k > 0), carry.U_prev, U_cmd)
    if limited:
        d = deliver(U_apply, kF, kM, omax2)
        U_del, clipped, w2 = d.U, d.clipped, d.omega2
    else:
        U_del, clipped, w2 = U_apply, jnp.zeros(4, bool), jnp.full(4, jnp.nan)
    bounds = _bounds(params)
    hs = h / substeps
    x_s = carry.x

    def f(t, x):
        return _held_rhs(t, x, _input_for_rhs(U_del, x_s, x), pp, imp.wind, gusts, use_gusts)

    x = carry.x
    viol_t, viol_c, viol_ex = carry.viol_t, carry.viol_c, carry.viol_ex
    for i in range(substeps):
        ts = t_k + i * hs
        x_new = _rk_step(f, ts, x, hs, method)
        ex0, ex1 = _excess(x, bounds), _excess(x_new, bounds)
        crossed = (ex1 > 0) & (ex0 <= 0)
        frac = jnp.where(crossed, -ex0 / jnp.where(crossed, ex1 - ex0, 1.0), jnp.inf)
        c = jnp.argmin(frac)
        new_viol = active & (viol_c < 0) & jnp.any(ex1 > 0)
        c = jnp.where(jnp.any(crossed), c, jnp.argmax(ex1))
        t_cross = ts + hs * jnp.where(jnp.isfinite(frac[c]), frac[c], 0.0)
        viol_t = jnp.where(new_viol, t_cross, viol_t)
        viol_c = jnp.where(new_viol, c.astype(jnp.int32), viol_c)
        in_viol = active & (viol_c >= 0)
        viol_ex = jnp.where(in_viol, jnp.fmax(viol_ex, ex1[jnp.maximum(viol_c, 0)]), viol_ex)
        x = x_new
    x = jnp.where(active, x, carry.x)
    finite = jnp.all(jnp.isfinite(x))
    stopped = carry.stopped | (active & ((viol_c >= 0) | ~finite))
    n = active.astype(jnp.int32)
    new = _Carry(
        x=x,
        U_last=jnp.where(active, U_cmd, carry.U_last),
        U_prev=jnp.where(active, U_cmd, carry.U_prev),
        stopped=stopped,
        viol_t=viol_t,
        viol_c=viol_c,
        viol_ex=viol_ex,
        t_end=jnp.where(active, t_k + h, carry.t_end),
        n_sat=carry.n_sat + n * jnp.any(clipped),
        n_rotor_sat=carry.n_rotor_sat + n * clipped,
        max_w2=jnp.where(active, jnp.fmax(carry.max_w2, w2), carry.max_w2),
        n_samples=carry.n_samples + n,
        n_held=carry.n_held + n * held,
    )
    return new


def _initial_carry(x0, t1, limited: bool) -> _Carry:
    """The loop's state before the first sample: at ``x0``, no command yet (zeros), no violation."""
    nan = jnp.full((), jnp.nan)
    zero6 = jnp.zeros(6)
    return _Carry(
        x=jnp.asarray(x0, jnp.float64),
        U_last=zero6,
        U_prev=zero6,
        stopped=jnp.zeros((), bool),
        viol_t=nan,
        viol_c=jnp.full((), -1, jnp.int32),
        viol_ex=nan,
        t_end=jnp.zeros(()) * t1,
        n_sat=jnp.zeros((), jnp.int32),
        n_rotor_sat=jnp.zeros(4, jnp.int32),
        max_w2=jnp.full(4, -jnp.inf) if limited else jnp.full(4, jnp.nan),
        n_samples=jnp.zeros((), jnp.int32),
        n_held=jnp.zeros((), jnp.int32),
    )


def _labelled(final: _Carry, xs_b, params: Params, t1, dt, save_every, settings, limited: bool) -> ImplementedRun:
    """The :class:`ImplementedRun` of a finished loop: the saved grid (the states after each block of
    ``save_every`` periods, then the stop), L and the margins on it, and the label."""
    n_out = settings.n_save - 1
    # entry j < n_out: the state after j·save_every periods, if the run got that far; the last: the stop
    js = jnp.arange(n_out)
    reached = js * save_every <= final.n_samples
    valid = jnp.concatenate([reached, jnp.ones(1, bool)])
    ts = jnp.concatenate([jnp.minimum(js * save_every * dt, t1), final.t_end[None]])
    xs = jnp.concatenate([xs_b, final.x[None]])
    ts_out = jnp.where(valid, ts, jnp.nan)
    xs_out = jnp.where(valid[:, None], xs, jnp.nan)
    margins = jax.vmap(domain_margins, (0, None))(xs_out, params)
    inside = jnp.all(margins > 0, axis=-1) & valid
    L = jnp.where(inside, jax.vmap(lyapunov, (0, None))(xs_out, params), jnp.nan)
    run_min = jax.lax.cummin(jnp.where(inside, L, jnp.inf))
    max_rise = jnp.max(jnp.where(inside, L - run_min, 0.0))
    min_margin = jnp.min(jnp.where(valid[:, None], margins, jnp.inf))

    x_end = final.x
    e = x_end[0:3] - params.target.tau
    dist = jnp.sqrt(jnp.sum(e * e))
    s = settings
    at_target = (
        (dist <= params.target.radius)
        & (jnp.max(jnp.abs(x_end[6:9])) <= s.speed_tol)
        & (jnp.max(jnp.abs(x_end[9:12])) <= s.rate_tol)
        & jnp.all(jnp.abs(x_end[3:6]) <= s.angle_tol_frac * params.limits.angle_max)
    )
    outcome = jnp.select(
        [~jnp.all(jnp.isfinite(x_end)), final.viol_c >= 0, at_target],
        [NONFINITE, VIOLATED, CONVERGED],
        default=NOT_CONVERGED,
    ).astype(jnp.int32)
    periods = jnp.maximum(final.n_samples, 1)
    return ImplementedRun(
        ts=ts_out,
        xs=xs_out,
        L=L,
        valid=valid,
        outcome=outcome,
        t_end=final.t_end,
        x_end=x_end,
        final_distance=dist,
        violation_time=final.viol_t,
        violation_constraint=final.viol_c,
        violation_excess=final.viol_ex,
        saturation_fraction=final.n_sat / periods,
        rotor_saturation=final.n_rotor_sat / periods,
        max_omega2=final.max_w2 if limited else jnp.full(4, jnp.nan),
        n_samples=final.n_samples,
        n_held=final.n_held,
        max_L_rise=max_rise,
        min_margin=min_margin,
    )


def simulate_implemented_batchable(
    x0,
    params: Params,
    t1,
    implementation: Implementation,
    save_every,
    *,
    settings: Settings,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
    noisy: bool = True,
) -> ImplementedRun:
    """Pure core of a sampled run (:func:`simulate_implemented`): no validation; ``jit``- and
    ``vmap``-able over ``x0``, ``params``, ``t1`` and the implementation's numeric leaves.

    Args:
        x0: initial true state (12,) inside D(L).
        params: the controller's :class:`~lbcs_jax.Params`.
        t1: horizon, s (may be traced).
        implementation: :class:`~lbcs_jax.implementation.Implementation` with ``control_rate_hz`` given.
        save_every: control periods between saved states, int (may be traced: :func:`grid`). The run
            scans (n_save − 1)·save_every periods; those past t1 do nothing, so a batch with per-sample
            rates or horizons takes the largest ``save_every``.
        settings: :class:`~lbcs_jax.Settings` (static): n_save − 1 saved blocks; its ``speed_tol``,
            ``rate_tol``, ``angle_tol_frac`` define ``converged``.
        method: key of :data:`METHODS` (static); substeps: RK steps per period (static).
        noisy: draw the sampled-state noise (static; default True). False leaves the draw out, for an
            implementation whose ``noise_std`` is zero (:func:`is_noisy`): the same measured states, a
            program several times cheaper per period, results equal to rounding (XLA compiles the other
            program's arithmetic differently).

    Returns:
        :class:`ImplementedRun` with n_save saved times: n_save − 1 at multiples of ``save_every``
        periods, then the stop.
    """
    imp = implementation
    dt = 1.0 / imp.control_rate_hz
    pp = plant_params(params, imp)
    limited = imp.thrust_to_weight is not None
    kF = params.physical.k_F if imp.k_F is None else imp.k_F
    kM = params.physical.k_M if imp.k_M is None else imp.k_M
    omax2 = omega_max_squared(imp.thrust_to_weight, pp.physical.m, pp.physical.g, kF) if limited else jnp.inf
    keys = _keys(imp)
    gusts = gust_parameters(imp)
    use_gusts = True  # amplitude 0 gives a zero force; the sum is cheap against eq. (30)
    carry = _initial_carry(x0, t1, limited)
    step = partial(
        _period,
        params=params,
        pp=pp,
        imp=imp,
        dt=dt,
        t1=t1,
        keys=keys,
        gusts=gusts,
        omax2=omax2,
        kF=kF,
        kM=kM,
        static=(method, substeps, limited, use_gusts, noisy),
    )
    n_out = settings.n_save - 1

    def block(c, j):
        c2 = jax.lax.fori_loop(j * save_every, (j + 1) * save_every, lambda k, cc: step(cc, k), c)
        return c2, c.x

    final, xs_b = jax.lax.scan(block, carry, jnp.arange(n_out))
    return _labelled(final, xs_b, params, t1, dt, save_every, settings, limited)


_core_jit = jax.jit(simulate_implemented_batchable, static_argnames=("settings", "method", "substeps", "noisy"))


def grid(t1: float, rate_hz: float, n_save: int) -> int:
    """``save_every`` for a horizon ``t1`` (s) at ``rate_hz`` with ``n_save`` saved times: ⌈n/(n_save − 1)⌉
    periods, n = ⌈t1·f⌉ (a last, shorter period ends at t1)."""
    n_periods = max(1, math.ceil(float(t1) * float(rate_hz) * (1 - 1e-12)))
    return max(1, -(-n_periods // (n_save - 1)))


def _from_trajectory(tr) -> ImplementedRun:
    nan = jnp.full((), jnp.nan)
    return ImplementedRun(
        ts=tr.ts,
        xs=tr.xs,
        L=tr.L,
        valid=tr.valid,
        outcome=tr.outcome,
        t_end=tr.t_end,
        x_end=tr.x_end,
        final_distance=tr.final_distance,
        violation_time=nan,
        violation_constraint=jnp.full((), -1, jnp.int32),
        violation_excess=nan,
        saturation_fraction=jnp.zeros(()),
        rotor_saturation=jnp.zeros(4),
        max_omega2=jnp.full(4, jnp.nan),
        n_samples=jnp.zeros((), jnp.int32),
        n_held=jnp.zeros((), jnp.int32),
        max_L_rise=tr.max_L_rise,
        min_margin=tr.min_margin,
    )


def simulate_implemented(
    x0,
    params: Params,
    t1: float,
    *,
    implementation: Implementation,
    settings: Settings | None = None,
    method: str = DEFAULT_METHOD,
    substeps: int = DEFAULT_SUBSTEPS,
) -> ImplementedRun:
    """Simulate eq. (30) as flown under ``implementation`` from ``x0`` over [0, t1] and label the outcome.

    The ideal ``Implementation()`` delegates to :func:`lbcs_jax.simulate` (bit for bit; ``settings``
    default :data:`~lbcs_jax.simulate.SIMULATE_SETTINGS`, its labels). Otherwise ``control_rate_hz`` must
    be given and the sampled loop of this module runs (``settings`` default :class:`~lbcs_jax.Settings`:
    its ``n_save`` bounds the saved times, its settled-set tolerances define ``converged``).

    Args:
        x0: initial true state (12,) strictly inside D(L), eq. (5) order, SI units.
        params: the controller's :class:`~lbcs_jax.Params` (the plant's are these with the mismatch factors).
        t1: horizon, s, > 0.
        implementation: :class:`~lbcs_jax.implementation.Implementation`.
        settings: :class:`~lbcs_jax.Settings` or ``None``.
        method: fixed-step RK method between samples, key of :data:`METHODS`.
        substeps: RK steps per control period, >= 1.

    Returns:
        :class:`ImplementedRun`; ``run.label`` is the outcome, ``run.violation`` the violation, if any.

    Raises:
        ValueError: invalid parameters, state, horizon, method or substeps; an implementation with
            effects but ``control_rate_hz=None`` (continuous control runs the paper's loop only).
    """
    require_x64()
    if not isinstance(implementation, Implementation):
        raise ValueError(f"implementation must be an lbcs_jax.Implementation, got {type(implementation).__name__}")
    if not (np.isfinite(float(t1)) and float(t1) > 0):
        raise ValueError(f"t1 must be a finite time > 0, got {t1}")
    if implementation.is_ideal():
        return _from_trajectory(simulate(x0, params, t1, settings=settings))
    if implementation.control_rate_hz is None:
        raise ValueError(
            f"implementation has {', '.join(implementation.effects())} but control_rate_hz=None: continuous "
            "control runs the paper's ideal loop only; give a control rate"
        )
    if np.ndim(implementation.control_rate_hz) != 0:
        raise ValueError(
            "simulate_implemented runs one implementation; for batches vmap simulate_implemented_batchable"
        )
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    s = Settings() if settings is None else run_settings(settings)
    validate_params(params)
    x0 = validate_state(x0, params)
    if np.ndim(x0) != 1:
        raise ValueError(f"x0 must have shape (12,), got {np.shape(x0)}")
    save_every = grid(t1, float(implementation.control_rate_hz), s.n_save)
    return _core_jit(
        x0,
        params,
        as_f64(t1),
        implementation,
        jnp.asarray(save_every, jnp.int32),
        settings=s,
        method=method,
        substeps=substeps,
        noisy=is_noisy(implementation),
    )
