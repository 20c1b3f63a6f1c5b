"""Where the right-hand side's time goes: ns per lane of the barrier field across lane counts and layouts,
the per-element cost of XLA:CPU's element-wise functions, and numba's field, in one process on one thread.

    python benchmarks/rhs_layouts.py [--widths 1 4 16 64 256 1024] [--rounds 3] [--evals 64000] [--json OUT]

Issue 18 asks why one evaluation costs ~3× numba's. Rows (each a ``fori_loop`` of evaluations of the
scenario 1 field at ``lanes`` random states inside D(L), best of ``--rounds``, the variants interleaved
in each round so that machine drift affects all alike):

- ``lanes``: ``vmap(form.vector_field)`` over (lanes, 12) states with per-lane parameters, as
  ``lanes.lane_solve`` evaluates it;
- ``shared_params``: the same with one parameter set (closed over: constants to XLA);
- ``transposed``: states (12, lanes), the lane axis minor;
- ``soa``: :func:`soa_field`, the field written out component by component on a tuple of 12 (lanes,)
  arrays (no slicing, no concatenation; equal to the tool's field to 2e-14, checked here);
- ``soa_boundaries``: the same with its shared terms (sines and cosines, tanh and exp of η, then the
  arms, G, B and the margins) each computed once behind a fusion boundary (:func:`materialize`).

Then the cost per element of each XLA function the field uses (on 1024 elements), the operations
in each variant's compiled HLO (:func:`op_counts`: XLA copies a producer into every consumer kernel,
transcendental functions included — 43 sines and cosines in ``soa`` where 9 are needed), what the
operations of ``soa_boundaries`` cost at those rates (:func:`arithmetic_floor_ns`), and numba's field.
"""

import os

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import lbcs_jax as lb  # noqa: E402
from lbcs_jax.formulation import FORMULATIONS  # noqa: E402
from lbcs_jax.sweep import broadcast_params  # noqa: E402


def _cond_identity(xs):
    # a predicate XLA cannot fold (the first value is not one NaN payload arithmetic never produces),
    # and branches that differ: otherwise XLA drops the conditional, and the boundary with it
    first = jnp.ravel(jax.tree.leaves(xs)[0])[0]
    never = jax.lax.bitcast_convert_type(first, jnp.int64) == -0x0008_DEAD_BEEF_0001
    return jax.lax.cond(never, lambda v: jax.tree.map(jnp.zeros_like, v), lambda v: v, xs)


def materialize(xs):
    """``xs`` unchanged, behind a fusion boundary: no XLA kernel spans a conditional, so its consumers
    read it from memory instead of recomputing it (``jax.lax.optimization_barrier`` does not do this:
    XLA:CPU removes it before fusion). Unbatched arrays only (under vmap the predicate would be
    batched and the conditional a select)."""
    return _cond_identity(xs)


# HLO opcode -> the element cost (element_costs) it is charged at in arithmetic_floor_ns
_CHARGED = {
    "add": "add",
    "subtract": "add",
    "negate": "add",
    "abs": "add",
    "multiply": "multiply",
    "divide": "divide",
    "exponential": "exp",
    "tanh": "tanh",
    "sine": "sin",
    "cosine": "cos",
}


def soa_field(y, p, *, boundary=lambda xs: xs):
    """ẏ of the barrier formulation (``formulation.barrier_vector_field``) on a tuple of 12 (lanes,)
    arrays, one parameter set ``p``; returns a tuple of 12. ``boundary`` (identity by default, or
    :func:`materialize`) is applied to the shared terms."""
    gn, lim, l = p.gains, p.limits, p.physical.l
    vmax, amax = [lim.vel_max[k] for k in range(6)], [lim.angle_max[k] for k in range(3)]
    e, ang, eta = y[0:3], y[3:6], y[6:12]
    phi, theta, psi = ang
    trig = (jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta), jnp.cos(psi), jnp.sin(psi))
    half = (jnp.sin(phi / 2) ** 2, jnp.sin(theta / 2) ** 2, jnp.sin(psi / 2) ** 2)
    vel = [vmax[k] * jnp.tanh(eta[k]) for k in range(6)]
    m = [jnp.exp(-2.0 * jnp.abs(eta[k])) for k in range(6)]
    (cf, sf, ct, st, cp, sp), (hf, ht, hp), vel, m = boundary((trig, half, vel, m))
    D = [0.5 * vmax[k] ** 2 * (4.0 * m[k] / (1.0 + m[k]) ** 2) for k in range(6)]
    S = [0.5 * (amax[k] - ang[k]) * (amax[k] + ang[k]) for k in range(3)]
    ct_cp_m1, cf_cp_m1 = -2.0 * ht * cp - 2.0 * hp, -2.0 * hf * cp - 2.0 * hp
    a = [
        e[0] + l * ct_cp_m1,
        e[1] + l * ct * sp,
        e[2] - l * st,
        e[0] + l * (sf * st * cp - cf * sp),
        e[1] + l * (cf_cp_m1 + sf * st * sp),
        e[2] + l * sf * ct,
    ]
    G = 0.5 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) + gn.eps**2
    B = sum(gn.xi[k] / S[k] for k in range(3)) + sum(gn.gamma[k] / D[k] for k in range(6))
    a, G, B, D, S = boundary((a, G, B, D, S))
    f123 = [(1.0 + B) * e[k] + a[k] + a[k + 3] for k in range(3)]
    g1 = l * (a[3] * cf * st * cp + a[3] * sf * sp - a[4] * sf * cp + a[4] * cf * st * sp + a[5] * cf * ct)
    g2 = l * (-a[0] * st * cp - a[1] * st * sp - a[2] * ct + a[3] * sf * ct * cp + a[4] * sf * ct * sp)
    g2 = g2 - l * a[5] * sf * st
    g3 = l * (-a[0] * ct * sp + a[1] * ct * cp - a[3] * sf * st * sp - a[3] * cf * cp - a[4] * cf * sp)
    g3 = g3 + l * a[4] * sf * st * cp
    g = [g1 + gn.xi[0] * G / S[0] ** 2 * phi, g2 + gn.xi[1] * G / S[1] ** 2 * theta]
    g.append(g3 + gn.xi[2] * G / S[2] ** 2 * psi)
    fg = f123 + g
    eta_dot = [
        -(fg[k] + gn.delta[k] * vel[k]) * vmax[k] * D[k] / (2.0 * (D[k] * D[k] + gn.gamma[k] * G)) for k in range(6)
    ]
    return tuple(vel) + tuple(eta_dot)


def states(params, n, *, seed=0):
    """n barrier states inside D(L) around scenario 1's target: offsets ±3 m, half the angle bounds, 0.9 vmax."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 12))
    x[:, 0:3] = np.asarray(params.target.tau) + rng.uniform(-3, 3, (n, 3))
    x[:, 3:6] = rng.uniform(-0.5, 0.5, (n, 3)) * np.asarray(params.limits.angle_max)
    x[:, 6:12] = rng.uniform(-0.9, 0.9, (n, 6)) * np.asarray(params.limits.vel_max)
    return jax.vmap(FORMULATIONS["barrier"].to_internal, (0, None))(jnp.asarray(x), params)


def variants(params, lanes, reps):
    """name -> (jitted loop of ``reps`` evaluations, its argument) for ``lanes`` lanes."""
    form = FORMULATIONS["barrier"]
    pb = broadcast_params(params, lanes)
    y = states(params, lanes)
    vf = form.vector_field

    def loop(f):
        return jax.jit(
            lambda y: jax.lax.fori_loop(0, reps, lambda i, y: jax.tree.map(lambda a, b: a + 1e-12 * b, y, f(y)), y)
        )

    soa_y = tuple(y[:, k] for k in range(12))
    return {
        "lanes": (loop(lambda y: jax.vmap(vf)(y, pb)), y),
        "shared_params": (loop(lambda y: jax.vmap(vf, (0, None))(y, params)), y),
        "transposed": (loop(lambda y: jax.vmap(vf, (1, 0), 1)(y, pb)), y.T),
        "soa": (loop(lambda y: soa_field(y, params)), soa_y),
        "soa_boundaries": (loop(lambda y: soa_field(y, params, boundary=materialize)), soa_y),
    }


def op_counts(params, *, lanes=64) -> dict:
    """variant -> {HLO opcode: count} of :data:`_CHARGED`'s opcodes in its compiled HLO (one evaluation).
    A count is of instructions, not of evaluations: one inside a fusion with a (lanes, 12) output runs
    once per output element that needs it."""
    out = {}
    for name, (f, arg) in variants(params, lanes, 1).items():
        ops = re.findall(r"= f64\[[^\]]*\]\S* ([a-z-]+)\(", f.lower(arg).compile().as_text())
        out[name] = {op: ops.count(op) for op in _CHARGED}
    return out


def element_costs(rounds, *, n=1024, reps=2000):
    """ns per element of XLA:CPU's element-wise functions on n float64 values (best of ``rounds``)."""
    x = jnp.linspace(0.1, 0.9, n)
    fns = {
        "add": lambda v: v + 1e-9,
        "multiply": lambda v: v * 1.0000001,
        "divide": lambda v: 1.0 / (v + 1.0),
        "exp": jnp.exp,
        "tanh": jnp.tanh,
        "sin": jnp.sin,
        "cos": jnp.cos,
    }
    out = {}
    for name, fn in fns.items():
        f = jax.jit(lambda y, fn=fn: jax.lax.fori_loop(0, reps, lambda i, y: 0.5 * fn(y) + 0.25, y))
        out[name] = _best(f, x, rounds) / (reps * n) * 1e9
    return out


def arithmetic_floor_ns(counts, costs) -> float:
    """ns per lane of the operations ``counts`` (opcode -> number) at ``costs`` ns per element each."""
    return sum(n * costs[_CHARGED[op]] for op, n in counts.items())


def _best(f, arg, rounds):
    jax.block_until_ready(f(arg))
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(f(arg))
        best = min(best, time.perf_counter() - t)
    return best


def max_relative_difference(params, *, n=256) -> float:
    """Largest |soa − tool| / |tool| over n random states (an independent check of :func:`soa_field`)."""
    y = states(params, n, seed=1)
    ref = jax.vmap(FORMULATIONS["barrier"].vector_field, (0, None))(y, params)
    diff = 0.0
    for boundary in (lambda xs: xs, materialize):
        got = jnp.stack(
            jax.jit(lambda y, b=boundary: soa_field(y, params, boundary=b))(tuple(y[:, k] for k in range(12))), 1
        )
        diff = max(diff, float(jnp.max(jnp.abs(got - ref) / jnp.maximum(jnp.abs(ref), 1e-300))))
    return diff


def run(widths, rounds, *, evals=64_000) -> dict:
    """The report: ns per lane of every variant at each width in ``widths`` (best of ``rounds``, about
    ``evals`` evaluations per lane count and variant), op counts, element costs, the floor, numba's field."""
    params = lb.scenario(1).params
    report = {"widths": list(widths), "rounds": rounds, "ns_per_lane": {}}
    report["soa_max_rel_diff"] = max_relative_difference(params)
    report["op_counts"] = op_counts(params)
    trig = {k: v["sine"] + v["cosine"] for k, v in report["op_counts"].items()}
    print("sines and cosines in the compiled field (9 needed):", trig)
    for lanes in widths:
        reps = max(20, evals // lanes)
        vs = variants(params, lanes, reps)
        for f, arg in vs.values():
            jax.block_until_ready(f(arg))  # compile
        best = dict.fromkeys(vs, float("inf"))
        for _ in range(rounds):
            for name, (f, arg) in vs.items():
                best[name] = min(best[name], _best(f, arg, 1))
        report["ns_per_lane"][str(lanes)] = {k: v / (reps * lanes) * 1e9 for k, v in best.items()}
        print(f"lanes {lanes:5d}: " + "  ".join(f"{k} {v:6.1f}" for k, v in report["ns_per_lane"][str(lanes)].items()))
    report["element_ns"] = element_costs(rounds)
    # the operations of the variant that computes each once, at their measured element costs
    report["arithmetic_floor_ns"] = arithmetic_floor_ns(report["op_counts"]["soa_boundaries"], report["element_ns"])
    print("element ns:", {k: round(v, 2) for k, v in report["element_ns"].items()})
    print(f"arithmetic floor {report['arithmetic_floor_ns']:.0f} ns per lane")
    import numba_baseline

    report["numba_rhs_ns"] = None  # numba is in the bench extra
    if numba_baseline.numba is not None:
        report["numba_rhs_ns"] = numba_baseline.rhs_ns(params)
        print(f"numba field {report['numba_rhs_ns']:.0f} ns per evaluation")
    return report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--widths", type=int, nargs="*", default=[1, 4, 16, 64, 256, 1024])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--evals", type=int, default=64_000, help="evaluations per lane-count and variant")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    report = run(args.widths, args.rounds, evals=args.evals)
    if args.json:
        from lbcs_jax.store import atomic_write_text

        atomic_write_text(args.json, json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
