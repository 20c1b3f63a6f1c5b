"""The sampled-data loop as a performance-minded user writes it in numba in a day (``prange`` over samples):
the baseline of ``benchmarks/sampled_throughput.py``.

Independent of lbcs_jax: eq. (30) is written out from the paper as printed (f1..f6, g1..g6 of section
IV-B with the arms of eq. (8) in their printed form x + l cθ cψ − τ4, …; the margins S1..S3, D1..D6 of
eqs. (11)–(19), G of eq. (21)); the plant is eq. (6) as printed. The loop, per control period of length
1/rate:

1. sample the state (no noise) and evaluate eq. (30) on it; an input that is undefined (its direction
   factor |·| ≤ 1e-9, or a non-finite quotient) keeps its last finite value (0 before the first), and all
   six keep theirs where the sampled state lies outside D(L) (docs/paper-notes.md, "The implemented loop");
2. hold the command over the period (zero-order hold) and pass it through eq. (4): U1 = |(U1x, U1y, U1z)|,
   Ω1²..Ω4² from eq. (4) solved for them, each clipped to [0, Ω_max²] (4 K_F Ω_max² = thrust-to-weight ·
   m g), the delivered (U1, U2, U3, U4) by eq. (4), the delivered thrust vector the delivered U1 along the
   commanded (U1x, U1y, U1z) (0 where the command is 0);
3. one classical RK4 step of eq. (6) over the period (the last one ends at t1);
4. check D(L) at the step's end: the first bound crossed (the one whose linearly interpolated crossing
   comes first) and its time are recorded, and the run stops there (eq. 30 is undefined outside D(L)).

A run ends ``nonfinite``, ``violated``, ``converged`` (within r_τ of τ, max |v, w, u| and max |q, p, r|
≤ their tolerances, every |angle| ≤ angle_tol_frac × its bound, at the end) or ``not_converged``. No
measurement noise, wind, gusts, model mismatch or delay: the workload of the benchmark has none.

``numba`` is in the ``bench`` extra, not a runtime dependency of lbcs_jax.

    python benchmarks/numba_sampled.py      # one short timing of the benchmark's workload
"""

import math
import time

import numpy as np

try:
    import numba
    from numba import njit, prange
except ImportError:  # pragma: no cover - the benchmark reports it
    numba = None

OUTCOMES = ("converged", "not_converged", "nonfinite", "violated")
"""Labels of :func:`run` (``outcome`` indexes it); compared with lbcs_jax's by name."""
CONSTRAINTS = ("phi", "theta", "psi", "v", "w", "u", "q", "p", "r")
"""The bounds of D(L), indexed by ``violation_constraint`` (−1: none)."""
REL_TOL = 1e-9
"""A thrust input of eq. (30) is undefined where its direction factor has magnitude ≤ this."""

# the parameter vector of param_vector()
_L, _M, _G, _IX, _IY, _IZ, _KAPPA, _TAU, _AMAX, _VMAX = 0, 1, 2, 3, 4, 5, 6, 12, 15, 18
_XI, _GAMMA, _DELTA, _EPS, _KF, _KM, _W2MAX, _RADIUS, _SPEED_TOL, _RATE_TOL, _ANGLE_FRAC = (
    24,
    27,
    33,
    39,
    40,
    41,
    42,
    43,
    44,
    45,
    46,
)
N_PARAMS = 47


def param_vector(p, *, thrust_to_weight, speed_tol=0.05, rate_tol=0.05, angle_tol_frac=0.5) -> np.ndarray:
    """Everything the loop reads, as one float64 vector (:data:`N_PARAMS`,).

    Args:
        p: an ``lbcs_jax.Params`` (only its values are read): the plant and the controller share them.
        thrust_to_weight: 4 K_F Ω_max² / (m g), > 0.
        speed_tol, rate_tol, angle_tol_frac: the ``converged`` rule (lbcs_jax's ``Settings`` defaults).
    """
    ph = p.physical
    m, g, kF = float(ph.m), float(ph.g), float(ph.k_F)
    q = np.concatenate(
        [
            [float(ph.l), m, g, float(ph.Ix), float(ph.Iy), float(ph.Iz)],
            np.asarray(ph.kappa, float),
            np.asarray(p.target.tau, float),
            np.asarray(p.limits.angle_max, float),
            np.asarray(p.limits.vel_max, float),
            np.asarray(p.gains.xi, float),
            np.asarray(p.gains.gamma, float),
            np.asarray(p.gains.delta, float),
            [float(p.gains.eps), kF, float(ph.k_M), thrust_to_weight * m * g / (4.0 * kF)],
            [float(p.target.radius), speed_tol, rate_tol, angle_tol_frac],
        ]
    )
    assert q.size == N_PARAMS
    return q


def _build(boundscheck=False):
    """Compile the loop (a fresh process compiles; numba caches nothing here)."""
    jit = njit(cache=False, fastmath=False, error_model="numpy", boundscheck=boundscheck)

    @jit
    def controls(X, q, U_last, U):
        """Eq. (30) at the sampled state X into U; undefined entries keep U_last's. Returns whether any was kept."""
        l, m, g = q[_L], q[_M], q[_G]
        t1, t2, t3 = q[_TAU], q[_TAU + 1], q[_TAU + 2]
        x, y, z = X[0], X[1], X[2]
        ph, th, ps = X[3], X[4], X[5]
        inside = True
        for i in range(3):
            if 0.5 * (q[_AMAX + i] - X[3 + i]) * (q[_AMAX + i] + X[3 + i]) <= 0.0:
                inside = False
        for i in range(6):
            if 0.5 * (q[_VMAX + i] - X[6 + i]) * (q[_VMAX + i] + X[6 + i]) <= 0.0:
                inside = False
        if not inside:
            for i in range(6):
                U[i] = U_last[i]
            return True
        cf, sf, ct, st, cp, sp = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
        # the six bracketed terms of eq. (8), printed: tau4 = tau1 + l, tau8 = tau2 + l
        A1 = x + l * ct * cp - (t1 + l)
        A2 = y + l * ct * sp - t2
        A3 = z - l * st - t3
        A4 = x + l * sf * st * cp - l * cf * sp - t1
        A5 = y + l * cf * cp + l * sf * st * sp - (t2 + l)
        A6 = z + l * sf * ct - t3
        ex, ey, ez = x - t1, y - t2, z - t3
        G = 0.5 * (ex * ex + ey * ey + ez * ez) + q[_EPS] * q[_EPS]
        S1 = 0.5 * (q[_AMAX] - ph) * (q[_AMAX] + ph)
        S2 = 0.5 * (q[_AMAX + 1] - th) * (q[_AMAX + 1] + th)
        S3 = 0.5 * (q[_AMAX + 2] - ps) * (q[_AMAX + 2] + ps)
        B = q[_XI] / S1 + q[_XI + 1] / S2 + q[_XI + 2] / S3
        for d in range(6):
            B += q[_GAMMA + d] / (0.5 * (q[_VMAX + d] - X[6 + d]) * (q[_VMAX + d] + X[6 + d]))
        f1 = (1.0 + B) * ex + A1 + A4
        f2 = (1.0 + B) * ey + A2 + A5
        f3 = (1.0 + B) * ez + A3 + A6
        g1 = (
            l * A4 * cf * st * cp
            + l * A4 * sf * sp
            - l * A5 * sf * cp
            + l * A5 * cf * st * sp
            + l * A6 * cf * ct
            + q[_XI] * G / (S1 * S1) * ph
        )
        g2 = (
            -l * A1 * st * cp
            - l * A2 * st * sp
            - l * A3 * ct
            + l * A4 * sf * ct * cp
            + l * A5 * sf * ct * sp
            - l * A6 * sf * st
            + q[_XI + 1] * G / (S2 * S2) * th
        )
        g3 = (
            -l * A1 * ct * sp
            + l * A2 * ct * cp
            - l * A4 * sf * st * sp
            - l * A4 * cf * cp
            - l * A5 * cf * sp
            + l * A5 * sf * st * cp
            + q[_XI + 2] * G / (S3 * S3) * ps
        )
        fg = (f1, f2, f3, g1, g2, g3)
        dirs = (cf * st * cp + sf * sp, cf * st * sp - sf * cp, ct * cf)
        inertia = (q[_IX], q[_IY], q[_IZ])
        held = False
        for k in range(6):
            vel = X[6 + k]
            Dk = 0.5 * (q[_VMAX + k] - vel) * (q[_VMAX + k] + vel)
            f_hi = 1.0 + q[_GAMMA + k] * G / (Dk * Dk)  # f4, f5, f6 and g4, g5, g6
            kap = q[_KAPPA + k]
            if k < 3:  # U1x, U1y, U1z
                grav = f_hi * g if k == 2 else 0.0
                num = -m * (fg[k] + q[_DELTA + k] * vel - grav) + f_hi * kap * vel
                den = f_hi * dirs[k]
                ok = abs(dirs[k]) > REL_TOL
            else:  # U2, U3 (times l in eq. 6), U4
                arm = l if k < 5 else 1.0
                num = -inertia[k - 3] * (fg[k] + q[_DELTA + k] * vel) + f_hi * arm * kap * vel
                den = f_hi * arm
                ok = True
            val = num / den if ok else math.nan
            if ok and math.isfinite(val):
                U[k] = val
            else:
                U[k] = U_last[k]
                held = True
        return held

    @jit
    def deliver(U, q, Ud):
        """U through eq. (4) and the rotor limits into Ud; returns whether some rotor was clipped."""
        kF, kM, w2max = q[_KF], q[_KM], q[_W2MAX]
        U1 = math.sqrt(U[0] * U[0] + U[1] * U[1] + U[2] * U[2])
        s, a, b, c = U1 / kF, U[3] / kF, U[4] / kF, U[5] / kM
        # eq. (4): s = sum, a = W3 - W1, b = W2 - W4, c = W1 - W2 + W3 - W4 (W = Omega^2)
        w13, w24 = 0.5 * (s + c), 0.5 * (s - c)
        c1, c2, c3, c4 = 0.5 * (w13 - a), 0.5 * (w24 + b), 0.5 * (w13 + a), 0.5 * (w24 - b)
        W1, W2, W3, W4 = (
            min(max(c1, 0.0), w2max),
            min(max(c2, 0.0), w2max),
            min(max(c3, 0.0), w2max),
            min(max(c4, 0.0), w2max),
        )
        U1d = kF * (W1 + W2 + W3 + W4)
        scale = U1d / U1 if U1 > 0.0 else 0.0
        Ud[0], Ud[1], Ud[2] = scale * U[0], scale * U[1], scale * U[2]
        Ud[3] = kF * (W3 - W1)
        Ud[4] = kF * (W2 - W4)
        Ud[5] = kM * (W1 - W2 + W3 - W4)
        return W1 != c1 or W2 != c2 or W3 != c3 or W4 != c4

    @jit
    def plant(X, U, q, dX):
        """Eq. (6), as printed."""
        l, m, g = q[_L], q[_M], q[_G]
        cf, sf = math.cos(X[3]), math.sin(X[3])
        ct, st = math.cos(X[4]), math.sin(X[4])
        cp, sp = math.cos(X[5]), math.sin(X[5])
        for i in range(6):
            dX[i] = X[6 + i]
        dX[6] = U[0] / m * (cf * st * cp + sf * sp) - q[_KAPPA] * X[6] / m
        dX[7] = U[1] / m * (cf * st * sp - sf * cp) - q[_KAPPA + 1] * X[7] / m
        dX[8] = U[2] / m * cf * ct - g - q[_KAPPA + 2] * X[8] / m
        dX[9] = l / q[_IX] * U[3] - l * q[_KAPPA + 3] * X[9] / q[_IX]
        dX[10] = l / q[_IY] * U[4] - l * q[_KAPPA + 4] * X[10] / q[_IY]
        dX[11] = U[5] / q[_IZ] - q[_KAPPA + 5] * X[11] / q[_IZ]

    @jit
    def simulate(x0, q, t1, rate, X):
        """One run from x0 over [0, t1]; the end state goes into X.

        Returns (outcome, t_end, violation time, violation constraint, periods, periods held, periods clipped)."""
        n = 12
        X[:] = x0
        U_last = np.zeros(6)
        U = np.empty(6)
        Ud = np.empty(6)
        k1, k2, k3, k4, tmp, Xn = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        dt = 1.0 / rate
        t_end, viol_t, viol_c = 0.0, math.nan, -1
        n_samples, n_held, n_sat = 0, 0, 0
        outcome = -1
        k = 0
        while True:
            tk = k * dt
            h = min(t1 - tk, dt)
            if h <= 0.0:
                break
            if controls(X, q, U_last, U):
                n_held += 1
            for i in range(6):
                U_last[i] = U[i]
            if deliver(U, q, Ud):
                n_sat += 1
            plant(X, Ud, q, k1)
            for i in range(n):
                tmp[i] = X[i] + 0.5 * h * k1[i]
            plant(tmp, Ud, q, k2)
            for i in range(n):
                tmp[i] = X[i] + 0.5 * h * k2[i]
            plant(tmp, Ud, q, k3)
            for i in range(n):
                tmp[i] = X[i] + h * k3[i]
            plant(tmp, Ud, q, k4)
            finite = True
            for i in range(n):
                Xn[i] = X[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                finite = finite and math.isfinite(Xn[i])
            n_samples += 1
            t_end = tk + h
            # D(L) at the step's end: the crossed bound whose interpolated crossing comes first
            first, worst, c_worst = math.inf, -math.inf, -1
            for i in range(9):
                bound = q[_AMAX + i]  # angle bounds then velocity bounds: contiguous in q
                ex0, ex1 = abs(X[3 + i]) - bound, abs(Xn[3 + i]) - bound
                if ex1 > 0.0 and ex0 <= 0.0:
                    frac = -ex0 / (ex1 - ex0)
                    if frac < first:
                        first, viol_c = frac, i
                if ex1 > worst:
                    worst, c_worst = ex1, i
            for i in range(n):
                X[i] = Xn[i]
            if worst > 0.0:
                if viol_c < 0:  # outside without a crossing in this step: the largest excess
                    viol_c, first = c_worst, 0.0
                viol_t = tk + h * first
                outcome = 3
                break
            if not finite:
                outcome = 2
                break
            k += 1
        for i in range(n):
            if not math.isfinite(X[i]):
                outcome = 2
        if outcome < 0:
            d2 = 0.0
            for i in range(3):
                d2 += (X[i] - q[_TAU + i]) ** 2
            settled = math.sqrt(d2) <= q[_RADIUS]
            for i in range(3):
                settled = settled and abs(X[6 + i]) <= q[_SPEED_TOL] and abs(X[9 + i]) <= q[_RATE_TOL]
                settled = settled and abs(X[3 + i]) <= q[_ANGLE_FRAC] * q[_AMAX + i]
            outcome = 0 if settled else 1
        return outcome, t_end, viol_t, viol_c, n_samples, n_held, n_sat

    def batch_body(X0, q, t1, rate):
        n = X0.shape[0]
        X = np.empty_like(X0)
        outcome = np.empty(n, np.int64)
        t_end, viol_t = np.empty(n), np.empty(n)
        viol_c, n_samples = np.empty(n, np.int64), np.empty(n, np.int64)
        n_held, n_sat = np.empty(n, np.int64), np.empty(n, np.int64)
        for i in prange(n):  # a plain range where numba compiles without parallel=True
            o, te, vt, vc, ns, nh, nsat = simulate(X0[i], q, t1, rate, X[i])
            outcome[i], t_end[i], viol_t[i], viol_c[i] = o, te, vt, vc
            n_samples[i], n_held[i], n_sat[i] = ns, nh, nsat
        return X, outcome, t_end, viol_t, viol_c, n_samples, n_held, n_sat

    batch = njit(cache=False, parallel=True, error_model="numpy", boundscheck=boundscheck)(batch_body)
    batch_serial = jit(batch_body)
    return batch, batch_serial


_COMPILED = {}


def compiled(*, boundscheck=False):
    """(batch (prange), batch_serial), compiled on first use; None without numba."""
    if numba is None:
        return None
    if boundscheck not in _COMPILED:
        _COMPILED[boundscheck] = _build(boundscheck)
    return _COMPILED[boundscheck]


ROW_FIELDS = ("x_end", "outcome", "t_end", "violation_time", "violation_constraint", "n_samples", "n_held", "n_sat")


def run(params, x0s, t1, *, rate_hz, thrust_to_weight, parallel=True, boundscheck=False) -> dict:
    """Every start through the loop; one row per start (:data:`ROW_FIELDS`, numpy arrays), plus
    ``wall_s`` (the run) and ``compile_s`` (the first call, on a one-period horizon, timed apart).

    Args:
        params: an ``lbcs_jax.Params`` (values only).
        x0s: starts (n, 12) inside D(L).
        t1: horizon, s.
        rate_hz: control rate, Hz; thrust_to_weight: sets Ω_max (eq. 4).
        parallel: ``prange`` over the starts (numba's threads) or one thread.
        boundscheck: every array index checked (tests), not for timings.
    """
    if numba is None:
        raise ImportError("numba_sampled needs numba: pip install -e '.[bench]'")
    fn = compiled(boundscheck=boundscheck)[0 if parallel else 1]
    X0 = np.ascontiguousarray(x0s, dtype=np.float64)
    q = param_vector(params, thrust_to_weight=thrust_to_weight)
    t = time.perf_counter()
    fn(X0[:1], q, 1.0 / rate_hz, float(rate_hz))
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    out = fn(X0, q, float(t1), float(rate_hz))
    wall = time.perf_counter() - t
    rows = dict(zip(ROW_FIELDS, out, strict=True))
    rows["label"] = np.asarray(OUTCOMES, dtype=object)[rows["outcome"]]
    return rows | {"wall_s": wall, "compile_s": compile_s}


if __name__ == "__main__":
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import sampled_throughput as st

    params, x0s, t1, rate, tw = st.workload(64)
    r = run(params, x0s, t1, rate_hz=rate, thrust_to_weight=tw)
    labels = dict(zip(*np.unique(r["label"], return_counts=True), strict=True))
    print(f"numba sampled prange: {len(x0s) / r['wall_s']:.1f} traj/s, compile {r['compile_s']:.1f} s, {labels}")
