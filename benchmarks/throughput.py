"""Throughput benchmark: lbcs_jax's batched `sweep` against a loop of scipy `solve_ivp` calls.

    python benchmarks/throughput.py --json benchmarks/last_run.json --plot benchmarks/last_run.png
    python benchmarks/throughput.py --quick                 # a few minutes: 200 starts, 5 for scipy
    python benchmarks/throughput.py --n 4 --scipy-n 2 --batch-sizes 1 4 --json out.json   # smoke size

Workloads (same seeded starts, same horizon 10 s, rtol 1e-8 and atol 1e-10 on both sides):
- ``benign``: Table 1 gains with δ3 = 100, starts on the vertical line through the target,
  offsets uniform in [−1, 1] m, at rest;
- ``stiff``: the same with Table 1's δ3 = 1000 (a 1 ms mode).
(Lateral offsets are not used: with Table 1's δ1, δ2 every such start stalls at the arrival,
docs/studies/roa.md.)

Both sides integrate the same closed loop (31) in the same coordinates, by default the package's
default ``barrier`` coordinates (``--coords natural`` for the paper's; there the benign workload
has no agreeing baseline: the velocities hug their bounds). Baseline: the closed loop re-written in
plain numpy (below, independent of lbcs_jax), one `solve_ivp` per sample with LSODA, Radau and
DOP853, on the first ``--scipy-n`` starts (its cost per trajectory does not depend on the batch);
the fastest method whose answers are all finite is the baseline. lbcs_jax: `lbcs_jax.sweep` with
its default workers (one chunk per CPU core at once) and lanes (``--lanes``; 16 persistent lanes per
chunk) at each batch (chunk) size, solvers per
workload (``--solver``; default Dopri8 and Tsit5 on benign; Tsit5, the default explicit solver,
and Kvaerno5 with a PI step controller and Newton tolerances 1e-5/1e-7 on stiff — see
``SOLVER_SETTINGS``). Batch sizes below 100 run on the first max(100, 10·batch) starts only
(their rate per trajectory is what is measured). Compilation is timed separately, on a 1 ms horizon
(the horizon is traced, so the same executable serves the real run). For comparison each solver also
runs with ``lanes=None`` (one vmapped ``diffeqsolve`` per chunk of 100, every sample stepping until the
chunk's slowest is done): ``lockstep_traj_per_s``.

Accuracy: both sides' final states on the baseline's starts are compared with each other
(``max_abs_final_state_diff_vs_scipy``) and with a reference (lbcs_jax Dopri8, rtol 1e-12,
atol 1e-14): ``max_err_vs_reference`` for each, so "equal accuracy" is measured, not assumed.
Where lbcs_jax is the more accurate at equal tolerances, LSODA and DOP853 are rerun with
tolerances tightened ×1/10 (up to ×1/1000) until their error is no larger, and the fastest run
that gets there is the baseline (``scipy_at_equal_accuracy``, ``ratio_at_equal_accuracy``, every
run in ``scipy_tightened``; ``--no-match-accuracy`` skips this).

Limits: ``fraction_of_limit`` divides by a FLOP bound (FLOPs per RHS from XLA's cost analysis ×
RHS evaluations ÷ a numpy matmul's FLOP rate), which this branchy, transcendental-heavy 12-state
system cannot approach. ``rhs_only_traj_per_s`` is the measured bound: the time of one vmapped RHS
evaluation per lane (``rhs_ns_per_lane``, ``--lanes`` lanes, one thread) × RHS evaluations per trajectory
(steps × ``EVALS_PER_STEP``), on every worker — the rate of an integrator whose only cost were its
right-hand side; ``fraction_of_rhs_only`` is how much of it ``sweep`` reaches."""

import argparse
import json
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import lbcs_jax as lb
from lbcs_jax.simulate import STIFF_STEP_CONTROL
from lbcs_jax.sweep import broadcast_params, default_workers, place


def _numpy_numerator(p):
    """(e, angles, vel, S, D) -> (num, G) of eq. (31): num = (f1, f2, f3, g1, g2, g3) + δ·vel, in numpy,
    written from the paper (sign-corrected), not from lbcs_jax."""
    l = float(p.physical.l)
    tau = np.asarray(p.target.tau)
    xi, dl, eps = np.asarray(p.gains.xi), np.asarray(p.gains.delta), float(p.gains.eps)
    gam = np.asarray(p.gains.gamma)

    def num(e, ang, vel, S, D):
        ph, th, ps = ang
        x, y, z = e + tau
        cf, sf, ct, st, cp, sp = np.cos(ph), np.sin(ph), np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
        a1 = x + l * ct * cp - (tau[0] + l)
        a2 = y + l * ct * sp - tau[1]
        a3 = z - l * st - tau[2]
        a4 = x + l * sf * st * cp - l * cf * sp - tau[0]
        a5 = y + l * cf * cp + l * sf * st * sp - (tau[1] + l)
        a6 = z + l * sf * ct - tau[2]
        G = 0.5 * e @ e + eps**2
        B = np.sum(xi / S) + np.sum(gam / D)
        f1 = (1 + B) * e[0] + a1 + a4
        f2 = (1 + B) * e[1] + a2 + a5
        f3 = (1 + B) * e[2] + a3 + a6
        g1 = l * a4 * (cf * st * cp + sf * sp) + l * a5 * (-sf * cp + cf * st * sp) + l * a6 * cf * ct
        g1 += xi[0] * G / S[0] ** 2 * ph
        g2 = -l * a1 * st * cp - l * a2 * st * sp - l * a3 * ct + l * a4 * sf * ct * cp + l * a5 * sf * ct * sp
        g2 += -l * a6 * sf * st + xi[1] * G / S[1] ** 2 * th
        g3 = (
            -l * a1 * ct * sp + l * a2 * ct * cp - l * a4 * (sf * st * sp + cf * cp) + l * a5 * (sf * st * cp - cf * sp)
        )
        g3 += xi[2] * G / S[2] ** 2 * ps
        return np.array([f1, f2, f3, g1, g2, g3]) + dl * vel, G

    return num


def numpy_closed_loop(p):
    """Eq. (31), sign-corrected, in numpy, natural coordinates x (12,)."""
    tau = np.asarray(p.target.tau)
    amax, vmax, gam = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max), np.asarray(p.gains.gamma)
    num_of = _numpy_numerator(p)

    def f(t, s):
        vel = s[6:]
        S = 0.5 * (amax - s[3:6]) * (amax + s[3:6])
        D = 0.5 * (vmax - vel) * (vmax + vel)
        num, G = num_of(s[:3] - tau, s[3:6], vel, S, D)
        return np.concatenate([vel, -num / (1 + gam * G / D**2)])

    return f


def numpy_barrier_closed_loop(p):
    """The same closed loop in the barrier coordinates y = (e, angles, η), vel = vmax·tanh η (12,):
    η̇ = −num·vmax·D / (2(D² + γG)) with D = ½vmax² sech²η computed without cancellation."""
    amax, vmax, gam = np.asarray(p.limits.angle_max), np.asarray(p.limits.vel_max), np.asarray(p.gains.gamma)
    num_of = _numpy_numerator(p)

    def f(t, y):
        eta = y[6:]
        vel = vmax * np.tanh(eta)
        m = np.exp(-2.0 * np.abs(eta))
        D = 0.5 * vmax**2 * 4.0 * m / (1.0 + m) ** 2
        S = 0.5 * (amax - y[3:6]) * (amax + y[3:6])
        num, G = num_of(y[:3], y[3:6], vel, S, D)
        return np.concatenate([vel, -num * vmax * D / (2.0 * (D * D + gam * G))])

    return f


def to_barrier_np(x, p):
    return np.concatenate([x[:3] - np.asarray(p.target.tau), x[3:6], np.arctanh(x[6:] / np.asarray(p.limits.vel_max))])


def from_barrier_np(y, p):
    vmax = np.asarray(p.limits.vel_max)
    return np.concatenate([y[:3] + np.asarray(p.target.tau), y[3:6], vmax * np.tanh(y[6:])])


def workload(name, n, seed=0):
    d3 = 100.0 if name == "benign" else 1000.0
    sc = lb.scenario(1, delta=(0.01, 0.05, d3, 2.0, 1.0, 5.0))
    off = lb.sample_box(jax.random.PRNGKey(seed), n, [-1.0], [1.0])
    x0s = place(np.zeros(12), ["z"], off, sc.params)
    return sc.params, x0s, 10.0


def run_scipy(params, x0s, t1, rtol, atol, method, coords="barrier"):
    """One solve_ivp per sample; returns final natural states (NaN where the solver failed)."""
    from scipy.integrate import solve_ivp

    if coords == "barrier":
        f, to, back = numpy_barrier_closed_loop(params), to_barrier_np, from_barrier_np
    else:
        f, to, back = numpy_closed_loop(params), (lambda x, p: x), (lambda y, p: y)
    np.seterr(all="ignore")  # trial states outside D(L) give NaN; the solver then fails and we record it
    out, nfev = [], 0
    t = time.perf_counter()
    for x0 in x0s:
        try:
            sol = solve_ivp(f, (0.0, t1), to(np.asarray(x0), params), method=method, rtol=rtol, atol=atol)
        except ValueError:  # e.g. Radau's finite-difference Jacobian stepping outside D(L): NaN
            out.append(np.full(12, np.nan))
            continue
        out.append(back(sol.y[:, -1], params) if sol.success else np.full(12, np.nan))
        nfev += sol.nfev
    return np.array(out), time.perf_counter() - t, nfev / len(x0s)


def run_jax(params, x0s, t1, settings, chunk, lanes):
    """(rows, wall s, compile s): compile on a 1 ms horizon (t1 is traced: same executable), then run."""
    t = time.perf_counter()
    lb.sweep(x0s[:chunk], params, 1e-3, settings=settings, chunk_size=chunk, lanes=lanes, progress=False, workers=1)
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    res = lb.sweep(x0s, params, t1, settings=settings, chunk_size=chunk, lanes=lanes, progress=False)
    return res, time.perf_counter() - t, compile_s


def final_states(params, x0s, t1, settings):
    """Final states from simulate (for the agreement check), one by one."""
    return np.array([np.asarray(lb.simulate(x0, params, t1, settings=settings).x_end) for x0 in x0s])


def flops_per_rhs(params):
    lowered = jax.jit(lb.paper.closed_loop).lower(jnp.zeros(12).at[2].set(84.0), params)
    cost = lowered.compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost.get("flops", float("nan")))


def rhs_seconds_per_lane(params, coords, lanes, reps=2000, *, clock=time.perf_counter, repeats=3):
    """Seconds per evaluation of the closed loop per lane, as the lanes evaluate it: vmapped over
    ``lanes`` states (XLA:CPU runs arrays this small on one thread; best of ``repeats``, timed by
    ``clock``: wall time by default, ``time.process_time`` for CPU time). Times steps × evaluations
    per step give the floor of an integration that did nothing but evaluate the right-hand side."""
    form = lb.formulation.FORMULATIONS[coords]
    pb = broadcast_params(params, lanes)
    x0 = jnp.zeros((lanes, 12)).at[:, 0:3].set(params.target.tau).at[:, 2].add(jnp.linspace(-0.9, 0.9, lanes))
    y = jax.vmap(form.to_internal)(x0, pb)
    f = jax.jit(lambda y: jax.lax.fori_loop(0, reps, lambda i, y: y + 1e-12 * jax.vmap(form.vector_field)(y, pb), y))
    f(y).block_until_ready()
    best = float("inf")
    for _ in range(repeats):
        t = clock()
        f(y).block_until_ready()
        best = min(best, clock() - t)
    return best / (reps * lanes)


def machine_flops():
    a = np.random.default_rng(0).standard_normal((1024, 1024))
    a @ a
    t = time.perf_counter()
    for _ in range(5):
        a @ a
    return 5 * 2 * 1024**3 / (time.perf_counter() - t)


# RHS evaluations per step: stages less the FSAL one (Tsit5 7 − 1, Dopri8 14 − 1; counted in
# tests/test_benchmark.py); for Kvaerno5 a rough count: 4 implicit stages × ~2 chord iterations
# + 1 explicit + 12 for the Jacobian by forward mode.
EVALS_PER_STEP = {"tsit5": 6, "dopri8": 13, "kvaerno5": 21, "sundman_dp5": 6, "sundman_dp8": 13}  # FSAL pairs


def markdown_table(report) -> str:
    """The table of docs/performance.md from a report (tests/test_docs.py checks they match)."""
    names = {"tsit5": "Tsit5", "dopri8": "Dopri8", "kvaerno5": "Kvaerno5 (PI, Newton 1e-5/1e-7)"}
    lines = [
        "| workload | lbcs_jax solver | steps/traj | lbcs_jax traj/s at batch "
        + " / ".join(str(b) for b in report["settings"].get("batch_sizes", [1, 10, 100, 1000]))
        + " | lockstep vmap traj/s (chunk 100) | scipy LSODA / Radau / DOP853 traj/s | ratio at equal tolerances | "
        "error vs reference, lbcs_jax / fastest scipy (m) | ratio at equal accuracy | RHS-only rate traj/s "
        "(fraction reached) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for wl, row in report["workloads"].items():
        sp = " / ".join(
            (f"**{v['traj_per_s']:.2f}**" if m == row["scipy_best"] else f"{v['traj_per_s']:.2f}")
            for m, v in row["scipy"].items()
        )
        for solver, v in row["jax"].items():
            bb, per = int(v["best_batch"]), {int(b): q for b, q in v["by_batch"].items()}  # JSON keys are str
            rates = " / ".join(
                (f"**{q['traj_per_s']:.1f}**" if b == bb else f"{q['traj_per_s']:.1f}") for b, q in sorted(per.items())
            )
            eq = v.get("scipy_at_equal_accuracy")
            eq_txt = "n/a"
            if eq is not None:
                bound, note = ("", "") if eq["reached"] else ("≥ ", ", still less accurate")
                eq_txt = (
                    f"{bound}{v['ratio_at_equal_accuracy']:.1f}× (scipy {eq['method']} at rtol "
                    f"{eq['rtol']:g}: {eq['max_err_vs_reference']:.1e}{note})"
                )
            lines.append(
                f"| {wl} | {names.get(solver, solver)} | {per[bb]['steps_per_traj']:.0f} | {rates} "
                f"| {v['lockstep_traj_per_s']:.1f} | {sp} "
                f"| {v['ratio_vs_scipy_best']:.1f}× | {v['max_err_vs_reference']:.1e} / "
                f"{row['scipy_max_err_vs_reference']:.1e} | {eq_txt} "
                f"| {v['rhs_only_traj_per_s']:.0f} ({v['fraction_of_rhs_only']:.0%}) |"
            )
    return "\n".join(lines)


def numba_rows(params, x0s, t1, args, ref_x, ns, row) -> dict:
    """The numba DOP853 baseline on every start (benchmarks/numba_baseline.py), prange over samples, at
    the base tolerance tightened in half decades (×1/√10, up to ×1/1000) until its error on the first
    ``ns`` starts against the reference is no larger than the most accurate lbcs_jax solver's, and
    serial at that tolerance (whole decades forced numba up to 10× more accurate than the tool it
    was compared with). Each lbcs_jax solver's ratio at equal accuracy is its best rate over the fastest numba
    prange run at least as accurate as it (measured one after the other, in the same run)."""
    import numba_baseline as nb

    if nb.numba is None:
        return {"error": "numba is not installed (pip install -e '.[bench]')"}
    target = min(v["max_err_vs_reference"] for v in row["jax"].values())
    k, out = 1, {}
    while True:
        rtol, atol = args.rtol / k, args.atol / k
        X, wall, steps, comp = nb.run(params, x0s, t1, rtol, atol, parallel=True)
        fin = np.all(np.isfinite(X[:ns]), axis=1)
        err = float(np.max(np.abs(X[:ns][fin] - ref_x[fin]))) if fin.any() else float("inf")
        out[f"rtol {rtol:g}"] = {"traj_per_s": len(x0s) / wall, "max_err_vs_reference": err}
        if err <= target or k >= 999:
            break
        k *= 10**0.5

    def stats(X, wall, steps, comp):
        failed = int(np.sum(~np.all(np.isfinite(X), axis=1)))
        return {
            "traj_per_s": len(x0s) / wall,
            "wall_s": wall,
            "steps_per_traj": steps,
            "compile_s": comp,
            "n_failed": failed,
        }

    prange = stats(X, wall, steps, comp)
    serial = stats(*nb.run(params, x0s, t1, rtol, atol, parallel=False))
    best = {s: v["by_batch"][v["best_batch"]]["traj_per_s"] for s, v in row["jax"].items()}
    ratio = {}
    for solver, v in row["jax"].items():  # each solver against the fastest numba run at least as accurate
        ok = [r["traj_per_s"] for r in out.values() if r["max_err_vs_reference"] <= v["max_err_vs_reference"]]
        ratio[solver] = best[solver] / (max(ok) if ok else prange["traj_per_s"])
    return {
        "rtol": rtol,
        "atol": atol,
        "reached": err <= target,
        "max_err_vs_reference": err,
        "target_err": target,
        "prange": prange,
        "serial": serial,
        "tightened": out,
        "rhs_ns": nb.rhs_ns(params),
        "threads": int(nb.numba.get_num_threads()),
        "ratio_at_equal_accuracy": ratio,
    }


def numba_table(report) -> str:
    """lbcs_jax against the numba DOP853 loop, per workload (printed after :func:`markdown_table`)."""
    lines = [
        "| workload | numba DOP853 rtol (equal accuracy) | numba prange / serial traj/s | numba steps/traj "
        "| numba RHS ns | error vs reference, numba (m) | lbcs_jax best traj/s (solver) | lbcs_jax / numba prange |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for wl, row in report["workloads"].items():
        nbr = row.get("numba")
        if not nbr or "error" in nbr:
            continue
        solver = max(nbr["ratio_at_equal_accuracy"], key=nbr["ratio_at_equal_accuracy"].get)  # the best ratio
        v = row["jax"][solver]
        rate = {int(b): q for b, q in v["by_batch"].items()}[int(v["best_batch"])]["traj_per_s"]  # JSON keys: str
        lines.append(
            f"| {wl} | {nbr['rtol']:g}{'' if nbr['reached'] else ' (not reached)'} | "
            f"{nbr['prange']['traj_per_s']:.1f} / {nbr['serial']['traj_per_s']:.1f} | "
            f"{nbr['prange']['steps_per_traj']:.0f} | {nbr['rhs_ns']:.0f} | {nbr['max_err_vs_reference']:.1e} | "
            f"{rate:.1f} ({solver}) | {nbr['ratio_at_equal_accuracy'][solver]:.2f}× |"
        )
    return "\n".join(lines)


DEFAULT_SOLVERS = {"benign": ["dopri8", "tsit5"], "stiff": ["tsit5", "kvaerno5"]}
SOLVER_SETTINGS = {
    "tsit5": {},
    "dopri8": {},
    # Plain integral control and Newton tolerances as tight as the step's reject ~half of
    # Kvaerno5's steps here; a PI controller and looser Newton tolerances do not (docs/performance.md).
    "kvaerno5": dict(STIFF_STEP_CONTROL),
    "sundman_dp5": {},
}
REFERENCE = {"solver": "dopri8", "rtol": 1e-12, "atol": 1e-14}


QUICK = {"n": 200, "scipy_n": 5, "batch_sizes": [1, 10, 100]}


def parse_args(argv=None):
    """The command line; ``--quick`` replaces --n, --scipy-n and --batch-sizes by :data:`QUICK`."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a few minutes instead of ~13: 200 starts, 5 for scipy, batch sizes 1 10 100 (noisier)",
    )
    ap.add_argument("--n", type=int, default=1000, help="starts for lbcs_jax (default %(default)d)")
    ap.add_argument("--scipy-n", type=int, default=20, help="starts for the scipy baseline (default %(default)d)")
    ap.add_argument("--workload", choices=("benign", "stiff", "both"), default="both")
    ap.add_argument("--batch-sizes", type=int, nargs="*", default=[1, 10, 100, 500, 1000])
    ap.add_argument("--lanes", type=int, default=16, help="sweep's lanes per chunk (default %(default)d)")
    ap.add_argument(
        "--solver",
        choices=("per-workload", "tsit5", "dopri8", "kvaerno5", "sundman_dp5", "all"),
        default="per-workload",
    )
    ap.add_argument("--coords", choices=("barrier", "natural"), default="barrier")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument(
        "--no-match-accuracy",
        dest="match_accuracy",
        action="store_false",
        help="skip rerunning the fastest scipy method at tighter tolerances until its error matches lbcs_jax's",
    )
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    ap.add_argument(
        "--no-numba",
        dest="numba",
        action="store_false",
        help="skip the numba DOP853 baseline (benchmarks/numba_baseline.py)",
    )
    args = ap.parse_args(argv)
    if args.quick:
        vars(args).update(QUICK)
    return args


def main(argv=None):
    args = parse_args(argv)
    report = {
        "machine": {
            "python": sys.version.split()[0],
            "jax": jax.__version__,
            "devices": str(jax.devices()),
            "numpy_matmul_flops": machine_flops(),
        },
        "settings": {
            "rtol": args.rtol,
            "atol": args.atol,
            "coords": args.coords,
            "n": args.n,
            "scipy_n": args.scipy_n,
            "workers": default_workers(),
            "batch_sizes": args.batch_sizes,
            "lanes": args.lanes,
            "solver_settings": SOLVER_SETTINGS,
            "reference": REFERENCE,
        },
        "workloads": {},
    }
    fpr = flops_per_rhs(lb.scenario(1).params)
    report["flops_per_rhs"] = fpr
    t_rhs = rhs_seconds_per_lane(lb.scenario(1).params, args.coords, args.lanes)
    report["rhs_ns_per_lane"] = t_rhs * 1e9
    for wl in ["benign", "stiff"] if args.workload == "both" else [args.workload]:
        params, x0s, t1 = workload(wl, args.n)
        ns = min(args.scipy_n, args.n)
        row = {"n": args.n, "scipy_n": ns, "t1": t1, "scipy": {}, "jax": {}}
        best = None
        scipy_x = {}
        for method in ("LSODA", "Radau", "DOP853"):
            xf, wall, nfev = run_scipy(params, x0s[:ns], t1, args.rtol, args.atol, method, args.coords)
            ok = bool(np.all(np.isfinite(xf)))
            row["scipy"][method] = {"traj_per_s": ns / wall, "wall_s": wall, "rhs_evals_per_traj": nfev, "all_ok": ok}
            scipy_x[method] = xf
            if ok and (best is None or wall < row["scipy"][best]["wall_s"]):
                best, best_x = method, xf
        row["scipy_best"] = best
        every = ["tsit5", "dopri8", "kvaerno5"] + (["sundman_dp5"] if args.coords != "natural" else [])
        solvers = {"per-workload": DEFAULT_SOLVERS[wl], "all": every}.get(args.solver, [args.solver])
        base = lb.Settings(formulation=args.coords, rtol=args.rtol, atol=args.atol, n_save=11, max_steps=500_000)
        ref_x = final_states(params, x0s[:ns], t1, base._replace(**REFERENCE))
        row["scipy_max_err_vs_reference"] = float(np.max(np.abs(best_x - ref_x))) if best else float("nan")
        for solver in solvers:
            s = base._replace(solver=solver, **SOLVER_SETTINGS[solver])
            per = {}
            for b in args.batch_sizes:
                if b > args.n:
                    continue
                m = args.n if b >= 100 else min(args.n, max(100, 10 * b))
                res, wall, compile_s = run_jax(params, x0s[:m], t1, s, b, args.lanes)
                per[b] = {
                    "n": m,
                    "traj_per_s": m / wall,
                    "wall_s": wall,
                    "compile_s": compile_s,
                    "steps_per_traj": float(np.mean(res.num_steps)),
                    "max_steps_in_batch": int(np.max(res.num_steps)),
                    "labels": sorted(set(res.label)),
                }
            lock_chunk = min(100, args.n)
            _, lock_wall, _ = run_jax(params, x0s, t1, s, lock_chunk, None)
            xj = final_states(params, x0s[:ns], t1, s)
            diff = float(np.max(np.abs(xj - best_x))) if best is not None else float("nan")
            bestb = max(per, key=lambda b: per[b]["traj_per_s"])
            evals = per[bestb]["steps_per_traj"] * EVALS_PER_STEP[solver]
            limit = report["machine"]["numpy_matmul_flops"] / (fpr * evals)
            floor = report["settings"]["workers"] / (evals * t_rhs)  # every core evaluating the RHS only
            ref = row["scipy"][best]["traj_per_s"] if best is not None else float("nan")
            row["jax"][solver] = {
                "settings": {k: getattr(s, k) for k in ("solver", "rtol", "atol", *SOLVER_SETTINGS[solver])},
                "by_batch": per,
                "best_batch": bestb,
                "lockstep_traj_per_s": args.n / lock_wall,
                "lockstep_chunk": lock_chunk,
                "max_abs_final_state_diff_vs_scipy": diff,
                "max_err_vs_reference": float(np.max(np.abs(xj - ref_x))),
                "agree": diff < 1e-5,
                "ratio_vs_scipy_best": per[bestb]["traj_per_s"] / ref,
                "limit_traj_per_s_from_flops": limit,
                "fraction_of_limit": per[bestb]["traj_per_s"] / limit,
                "rhs_only_traj_per_s": floor,
                "fraction_of_rhs_only": per[bestb]["traj_per_s"] / floor,
            }
        if "tsit5" in row["jax"] and "kvaerno5" in row["jax"]:
            st = {
                k: row["jax"][k]["by_batch"][row["jax"][k]["best_batch"]]["steps_per_traj"]
                for k in ("tsit5", "kvaerno5")
            }
            row["steps_ratio_tsit5_over_kvaerno5"] = st["tsit5"] / st["kvaerno5"]
        if best is not None and args.match_accuracy:
            # Equal accuracy, measured: rerun LSODA and DOP853 (Radau: 5x slower than both at the
            # base tolerance here, left out for time) with tolerances x1/10, x1/100, x1/1000 until
            # the error against the reference is no larger than each lbcs_jax solver's; the
            # fastest run that gets there is the baseline ("≥" if none does: the tightest runs).
            runs = {}  # (method, k) -> (traj/s, error)
            for m in ("LSODA", "DOP853"):
                if row["scipy"][m]["all_ok"]:
                    runs[m, 1] = (row["scipy"][m]["traj_per_s"], float(np.max(np.abs(scipy_x[m] - ref_x))))
            for v in row["jax"].values():
                target = v["max_err_vs_reference"]
                for m in sorted({m for m, _ in runs}):
                    k = 1
                    while runs[m, k][1] > target and k < 1000:
                        k *= 10
                        if (m, k) not in runs:
                            xf, wall, _ = run_scipy(params, x0s[:ns], t1, args.rtol / k, args.atol / k, m, args.coords)
                            runs[m, k] = (ns / wall, float(np.max(np.abs(xf - ref_x))))
                reached = [(r, m, k, e) for (m, k), (r, e) in runs.items() if e <= target]
                pick = max(reached) if reached else max((r, m, k, e) for (m, k), (r, e) in runs.items() if k == 1000)
                rate, m, k, err = pick
                v["scipy_at_equal_accuracy"] = {
                    "method": m,
                    "rtol": args.rtol / k,
                    "atol": args.atol / k,
                    "traj_per_s": rate,
                    "max_err_vs_reference": err,
                    "reached": bool(reached),
                }
                v["ratio_at_equal_accuracy"] = v["by_batch"][v["best_batch"]]["traj_per_s"] / rate
            row["scipy_tightened"] = {
                f"{m} rtol {args.rtol / k:g}": {"traj_per_s": r, "max_err_vs_reference": e}
                for (m, k), (r, e) in sorted(runs.items())
            }
        if args.numba and args.coords == "barrier":
            row["numba"] = numba_rows(params, x0s, t1, args, ref_x, ns, row)
        report["workloads"][wl] = row
        print(f"== {wl}: n={args.n} (scipy: first {ns}), t1={t1:g} s, rtol={args.rtol:g}, {args.coords} coordinates")
        for m, v in row["scipy"].items():
            print(
                f"  scipy {m:7s}: {v['traj_per_s']:9.2f} traj/s  {v['rhs_evals_per_traj']:9.0f} RHS evals/traj"
                f"{'' if v['all_ok'] else '  (some samples failed)'}"
            )
        for solver, v in row["jax"].items():
            b = v["best_batch"]
            p = v["by_batch"][b]
            print(
                f"  lbcs_jax {solver:8s}: {p['traj_per_s']:9.2f} traj/s at batch {b} "
                f"({p['steps_per_traj']:.0f} steps/traj, compile {p['compile_s']:.1f} s); "
                f"×{v['ratio_vs_scipy_best']:.2f} vs scipy {best}; "
                f"max |Δx_end| {v['max_abs_final_state_diff_vs_scipy']:.1e} (error vs reference "
                f"{v['max_err_vs_reference']:.1e}, scipy's {row['scipy_max_err_vs_reference']:.1e}); "
                f"{v['fraction_of_limit']:.1e} of the FLOP limit, {v['fraction_of_rhs_only']:.0%} of the "
                f"RHS-only rate {v['rhs_only_traj_per_s']:.0f} traj/s; lockstep vmap (chunk {v['lockstep_chunk']}): "
                f"{v['lockstep_traj_per_s']:.2f} traj/s"
            )
            if "scipy_at_equal_accuracy" in v:
                e = v["scipy_at_equal_accuracy"]
                print(
                    f"      at equal accuracy: scipy {e['method']} at rtol {e['rtol']:g}: "
                    f"{e['traj_per_s']:.2f} traj/s, "
                    f"error {e['max_err_vs_reference']:.1e}{'' if e['reached'] else ' (not reached)'}; "
                    f"×{v['ratio_at_equal_accuracy']:.1f}"
                )
            for bb, q in sorted(v["by_batch"].items()):
                print(f"      batch {bb:6d}: {q['traj_per_s']:9.2f} traj/s, max steps {q['max_steps_in_batch']}")
        if "numba" in row:
            nbr = row["numba"]
            if "error" in nbr:
                print(f"  numba: {nbr['error']}")
            else:
                for mode in ("prange", "serial"):
                    q = nbr[mode]
                    print(
                        f"  numba DOP853 {mode:6s}: {q['traj_per_s']:9.2f} traj/s at rtol {nbr['rtol']:g} "
                        f"({q['steps_per_traj']:.0f} steps/traj, compile {q['compile_s']:.1f} s, "
                        f"{q['n_failed']} failed); error vs reference {nbr['max_err_vs_reference']:.1e}"
                    )
                for solver, r in nbr["ratio_at_equal_accuracy"].items():
                    print(f"      lbcs_jax {solver} / numba prange at equal accuracy: ×{r:.2f}")
    report["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"FLOPs per RHS evaluation: {fpr:.0f}; {report['rhs_ns_per_lane']:.0f} ns per RHS evaluation and lane "
        f"({args.lanes} lanes, one thread); "
        f"numpy matmul: {report['machine']['numpy_matmul_flops'] / 1e9:.1f} GFLOP/s;"
        f" peak RSS {report['peak_rss_MiB']:.0f} MiB"
    )
    print(markdown_table(report))
    if any("numba" in row for row in report["workloads"].values()):
        print(numba_table(report))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2, default=str)
    if args.plot:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6, 4), layout="constrained")
        ax = fig.add_subplot()
        for wl, row in report["workloads"].items():
            for solver, v in row["jax"].items():
                bs = sorted(v["by_batch"])
                ax.loglog(bs, [v["by_batch"][b]["traj_per_s"] for b in bs], "o-", label=f"lbcs_jax {solver}, {wl}")
            ax.axhline(row["scipy"][row["scipy_best"]]["traj_per_s"], ls=":", label=f"scipy {row['scipy_best']}, {wl}")
        ax.set(xlabel="batch (chunk) size", ylabel="trajectories/s")
        ax.legend(fontsize=7)
        fig.savefig(args.plot, dpi=110)
    return report


if __name__ == "__main__":
    main()
