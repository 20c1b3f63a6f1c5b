"""The strongest baseline a performance-minded user writes in a day: the closed loop in numba,
integrated per trajectory by a compiled adaptive DOP853 loop (``numba.prange`` over samples).

Independent of lbcs_jax: the barrier-coordinate vector field is written out from the paper (eq. 31,
sign-corrected; y = (e, angles, η), vel = vmax·tanh η, D = ½vmax² sech² η without cancellation, as
``throughput.numpy_barrier_closed_loop``), and the integrator is Hairer's DOP853 as scipy implements it
(``scipy.integrate.DOP853``'s public tableau ``A, B, C, E3, E5``; its error norm, step-size rule and
initial-step heuristic), so a run can be checked step for step against ``solve_ivp(method="DOP853")``.
``numba`` is in the ``bench`` extra, not a runtime dependency of lbcs_jax.

    python benchmarks/numba_baseline.py     # the field against lbcs_jax, DOP853 against scipy, a timing
"""

import math
import time

import numpy as np

try:
    import numba
    from numba import njit, prange
except ImportError:  # pragma: no cover - the benchmark reports it
    numba = None

_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0


def _tableau():
    from scipy.integrate import DOP853

    return (
        np.ascontiguousarray(DOP853.A, dtype=np.float64),
        np.ascontiguousarray(DOP853.B, dtype=np.float64),
        np.ascontiguousarray(DOP853.C, dtype=np.float64),
        np.ascontiguousarray(DOP853.E3, dtype=np.float64),
        np.ascontiguousarray(DOP853.E5, dtype=np.float64),
    )


def param_vector(p) -> np.ndarray:
    """The parameters the closed loop reads, as one float64 vector (29,): l, τ (3), amax (3), vmax (6),
    ξ (3), γ (6), δ (6), ε (per-sample gains would be one vector per sample)."""
    return np.concatenate(
        [
            [float(p.physical.l)],
            np.asarray(p.target.tau, float),
            np.asarray(p.limits.angle_max, float),
            np.asarray(p.limits.vel_max, float),
            np.asarray(p.gains.xi, float),
            np.asarray(p.gains.gamma, float),
            np.asarray(p.gains.delta, float),
            [float(p.gains.eps)],
        ]
    )


def _build(boundscheck=False):
    """Compile the field and the integrators (numba caches nothing here: a fresh process compiles).

    ``boundscheck=True`` makes every array index checked (an IndexError instead of reading past ``q``;
    the tests use it, the timings do not).

    ``error_model="numpy"``: a division by zero gives inf/NaN as in numpy (a trial stage far outside
    the domain), which the error estimate then rejects, instead of raising ZeroDivisionError."""

    @njit(cache=False, fastmath=False, error_model="numpy", boundscheck=boundscheck)
    def field(y, q, out):
        # Scalars and ``out`` as scratch only: no array is allocated per call.
        l = q[0]
        t1, t2, t3 = q[1], q[2], q[3]
        e0, e1, e2 = y[0], y[1], y[2]
        ph, th, ps = y[3], y[4], y[5]
        cf, sf, ct, st, cp, sp = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
        x, yy, z = e0 + t1, e1 + t2, e2 + t3
        a1 = x + l * ct * cp - (t1 + l)
        a2 = yy + l * ct * sp - t2
        a3 = z - l * st - t3
        a4 = x + l * sf * st * cp - l * cf * sp - t1
        a5 = yy + l * cf * cp + l * sf * st * sp - (t2 + l)
        a6 = z + l * sf * ct - t3
        G = 0.5 * (e0 * e0 + e1 * e1 + e2 * e2) + q[28] * q[28]
        S0 = 0.5 * (q[4] - ph) * (q[4] + ph)
        S1 = 0.5 * (q[5] - th) * (q[5] + th)
        S2 = 0.5 * (q[6] - ps) * (q[6] + ps)
        B = q[13] / S0 + q[14] / S1 + q[15] / S2
        for k in range(6):  # out[k] = vel_k, out[6 + k] = D_k for now
            vm = q[7 + k]
            eta = y[6 + k]
            out[k] = vm * math.tanh(eta)
            m = math.exp(-2.0 * abs(eta))
            d = 2.0 * vm * vm * m / ((1.0 + m) * (1.0 + m))
            out[6 + k] = d
            B += q[16 + k] / d
        n0 = (1.0 + B) * e0 + a1 + a4
        n1 = (1.0 + B) * e1 + a2 + a5
        n2 = (1.0 + B) * e2 + a3 + a6
        n3 = l * a4 * (cf * st * cp + sf * sp) + l * a5 * (-sf * cp + cf * st * sp) + l * a6 * cf * ct
        n3 += q[13] * G / (S0 * S0) * ph
        n4 = -l * a1 * st * cp - l * a2 * st * sp - l * a3 * ct + l * a4 * sf * ct * cp + l * a5 * sf * ct * sp
        n4 += -l * a6 * sf * st + q[14] * G / (S1 * S1) * th
        n5 = -l * a1 * ct * sp + l * a2 * ct * cp - l * a4 * (sf * st * sp + cf * cp)
        n5 += l * a5 * (sf * st * cp - cf * sp) + q[15] * G / (S2 * S2) * ps
        for k in range(6):
            nk = (n0, n1, n2, n3, n4, n5)[k] + q[22 + k] * out[k]
            d = out[6 + k]
            out[6 + k] = -nk * q[7 + k] * d / (2.0 * (d * d + q[16 + k] * G))

    @njit(cache=False, error_model="numpy", boundscheck=boundscheck)
    def rms(v):
        s = 0.0
        for i in range(v.size):
            s += v[i] * v[i]
        return math.sqrt(s / v.size)

    @njit(cache=False, error_model="numpy", boundscheck=boundscheck)
    def dop853(y0, q, t1, rtol, atol, max_steps, A, Bw, C, E3, E5):
        """Integrate from 0 to t1; return (y(t1), steps, rejected, ok) as scipy's DOP853 does."""
        n = y0.size
        K = np.empty((13, n))
        y = y0.copy()
        f = np.empty(n)
        field(y, q, f)
        # initial step (Hairer; scipy.integrate._ivp.common.select_initial_step)
        scale = atol + np.abs(y) * rtol
        d0, d1 = rms(y / scale), rms(f / scale)
        h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        f1 = np.empty(n)
        field(y + h0 * f, q, f1)
        d2 = rms((f1 - f) / scale) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
        h = min(100.0 * h0, h1, t1)
        t = 0.0
        steps, rejected = 0, 0
        ynew = np.empty(n)
        tmp = np.empty(n)
        while t < t1:
            if steps >= max_steps:
                return y, steps, rejected, False
            min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
            h = max(h, min_step)
            accepted, was_rejected = False, False
            while not accepted:
                if h < min_step:
                    return y, steps, rejected, False
                tn = t + h
                if tn > t1:
                    tn = t1
                hh = tn - t
                K[0] = f
                for s in range(1, 12):
                    for i in range(n):
                        acc = 0.0
                        for j in range(s):
                            acc += K[j, i] * A[s, j]
                        tmp[i] = y[i] + hh * acc
                    field(tmp, q, K[s])
                for i in range(n):
                    acc = 0.0
                    for j in range(12):
                        acc += K[j, i] * Bw[j]
                    ynew[i] = y[i] + hh * acc
                field(ynew, q, K[12])
                e5, e3 = 0.0, 0.0
                for i in range(n):
                    sc = atol + max(abs(y[i]), abs(ynew[i])) * rtol
                    a5, a3 = 0.0, 0.0
                    for j in range(13):
                        a5 += K[j, i] * E5[j]
                        a3 += K[j, i] * E3[j]
                    e5 += (a5 / sc) ** 2
                    e3 += (a3 / sc) ** 2
                if e5 == 0.0 and e3 == 0.0:
                    err = 0.0
                else:
                    err = abs(hh) * e5 / math.sqrt((e5 + 0.01 * e3) * n)
                if not math.isfinite(err):
                    err = math.inf
                if err < 1.0:
                    factor = _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, _SAFETY * err ** (-1.0 / 8.0))
                    if was_rejected:
                        factor = min(1.0, factor)
                    h = abs(hh) * factor
                    accepted = True
                else:
                    h = abs(hh) * max(_MIN_FACTOR, _SAFETY * err ** (-1.0 / 8.0)) if math.isfinite(err) else hh * 0.2
                    was_rejected = True
                    rejected += 1
                    if steps + rejected >= max_steps:
                        return y, steps, rejected, False
            t = tn
            y[:] = ynew
            f[:] = K[12]
            steps += 1
        return y, steps, rejected, True

    def batch_body(Y0, Q, t1, rtol, atol, max_steps, A, Bw, C, E3, E5):
        n = Y0.shape[0]
        out = np.empty_like(Y0)
        steps = np.zeros(n, np.int64)
        ok = np.zeros(n, np.bool_)
        for i in prange(n):  # a plain range where numba compiles without parallel=True
            y, s, _, good = dop853(Y0[i], Q[i], t1, rtol, atol, max_steps, A, Bw, C, E3, E5)
            out[i] = y
            steps[i] = s
            ok[i] = good
        return out, steps, ok

    batch = njit(cache=False, parallel=True, error_model="numpy", boundscheck=boundscheck)(batch_body)
    batch_serial = njit(cache=False, error_model="numpy", boundscheck=boundscheck)(batch_body)

    return field, dop853, batch, batch_serial


_COMPILED = {}


def compiled(*, boundscheck=False):
    """(field, dop853, batch (prange), batch_serial), compiled on first use; None without numba."""
    if numba is None:
        return None
    if boundscheck not in _COMPILED:
        _COMPILED[boundscheck] = _build(boundscheck)
    return _COMPILED[boundscheck]


def field_np(y, p, *, boundscheck=True) -> np.ndarray:
    """The numba field at one barrier-coordinate state y (12,), indices checked (for tests)."""
    field = compiled(boundscheck=boundscheck)[0]
    out = np.empty(12)
    field(np.asarray(y, float), param_vector(p), out)
    return out


def run(params, x0s, t1, rtol, atol, *, parallel=True, max_steps=500_000):
    """Integrate every start; returns (final natural states (n, 12), wall s, mean steps, compile s).

    ``max_steps`` (accepted steps per start) is the benchmark's cap for lbcs_jax too; a start that reaches
    it, or whose step falls below the spacing of floating-point times, is a failure (NaN row).

    The first call compiles (timed separately on a 1 ms horizon, like lbcs_jax's)."""
    from throughput import from_barrier_np, to_barrier_np

    field, dop, batch, serial = compiled()
    fn = batch if parallel else serial
    tab = _tableau()
    Y0 = np.stack([to_barrier_np(np.asarray(x), params) for x in x0s])
    Q = np.tile(param_vector(params), (len(x0s), 1))
    t = time.perf_counter()
    fn(Y0[:1], Q[:1], 1e-3, rtol, atol, max_steps, *tab)
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    Y, steps, ok = fn(Y0, Q, float(t1), rtol, atol, max_steps, *tab)
    wall = time.perf_counter() - t
    X = np.stack([from_barrier_np(y, params) if good else np.full(12, np.nan) for y, good in zip(Y, ok, strict=True)])
    return X, wall, float(np.mean(steps)), compile_s


def rhs_ns(params, reps=200_000) -> float:
    """Wall time of one field evaluation (ns), a loop of ``reps`` calls inside numba."""
    if numba is None:
        raise ImportError("rhs_ns needs numba: pip install -e '.[bench]'")
    field = compiled()[0]
    q = param_vector(params)

    @njit(cache=False, error_model="numpy")
    def loop(y, q, reps):
        out = np.empty(12)
        acc = 0.0
        for _ in range(reps):
            field(y, q, out)
            acc += out[8]
            y[8] += 1e-300  # keep the call from being hoisted
        return acc

    y = np.zeros(12)
    y[2] = -0.5
    loop(y.copy(), q, 10)
    t = time.perf_counter()
    loop(y.copy(), q, reps)
    return (time.perf_counter() - t) / reps * 1e9


if __name__ == "__main__":
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import throughput

    params, x0s, t1 = throughput.workload("benign", 64)
    X, wall, steps, comp = run(params, x0s, t1, 1e-8, 1e-10)
    print(f"numba DOP853 prange: {len(x0s) / wall:.1f} traj/s, {steps:.0f} steps/traj, compile {comp:.1f} s")
    print(f"numba field: {rhs_ns(params):.0f} ns per evaluation")
