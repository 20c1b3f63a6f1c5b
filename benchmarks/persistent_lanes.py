"""Prototype: a persistent-lane ensemble loop, measured against `lbcs_jax.sweep`.

    python benchmarks/persistent_lanes.py [--n 1000] [--lanes 100] [--solver dopri8] [--workload benign]

A vmapped ``diffeqsolve`` steps every lane until the slowest one of its batch reaches t1. Here a
fixed number of lanes steps through one device-side ``lax.while_loop`` built on diffrax's public
step API (``solver.step``, ``PIDController.adapt_step_size``); a lane that reaches t1 (or its step
cap) writes its final state and is refilled with the next unstarted sample, so no lane idles while
samples remain. Only final states and step counts are produced — no save grid, no events, no
labels — so this measures the speed-up that restructuring `sweep` this way could give, and checks
that the final states agree with `sweep`'s solver (same solver, tolerances and step control).
"""

import argparse
import sys
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import lbcs_jax as lb  # noqa: E402
from lbcs_jax.formulation import FORMULATIONS  # noqa: E402
from lbcs_jax.simulate import make_controller, make_solver  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from throughput import SOLVER_SETTINGS, workload  # noqa: E402


def persistent_lanes(x0s, params, t1, settings: lb.Settings, lanes: int):
    """Final natural states (n, 12), steps (n,), whether t1 was reached (n,) and the last proposed step (n,)
    (s), ``lanes`` samples at a time."""
    form = FORMULATIONS[settings.formulation]
    term = diffrax.ODETerm(lambda t, y, args: form.vector_field(y, args))
    solver = make_solver(settings)
    ctrl = make_controller(settings).wrap(1)
    order = solver.error_order(term)
    n = x0s.shape[0]
    t1 = jnp.asarray(t1, float)
    clip_floor = float(t1)
    for _ in range(100):
        clip_floor = float(np.nextafter(clip_floor, -np.inf))

    def start(i):  # one lane's initial loop state for sample i
        y0 = form.to_internal(x0s[jnp.minimum(i, n - 1)], params)
        tnext, cs = ctrl.init(term, 0.0, t1, y0, None, params, solver.func, order)
        tnext = jnp.minimum(tnext, t1)
        ss = solver.init(term, 0.0, tnext, y0, params)
        return (jnp.zeros(()), tnext, y0, ss, cs, jnp.array(False), jnp.zeros((), jnp.int32), i)

    def step(lane):
        t, tn, y, ss, cs, jump, k, i = lane
        # The book-keeping of diffrax's own loop (_integrate.py): a NaN error estimate rejects
        # the step, and a next step ending within 100 ulp of t1 is clipped to t1.
        y1, err, _, ss1, res = solver.step(term, t, tn, y, params, ss, jump)
        err = jnp.where(jnp.isnan(err), jnp.inf, err)
        keep, t_new, tn_new, jump1, cs1, _ = ctrl.adapt_step_size(t, tn, y, y1, params, err, order, cs)
        keep = keep & (res == diffrax.RESULTS.successful)
        t_new = jnp.minimum(t_new, t1)
        tn_new = jnp.where(tn_new > clip_floor, jnp.where(keep, t1, t_new + 0.5 * (t1 - t_new)), tn_new)
        y = jnp.where(keep, y1, y)
        ss = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), ss1, ss)
        return (t_new, tn_new, y, ss, cs1, jump1, k + 1, i)

    start_v, step_v = jax.vmap(start), jax.vmap(step)

    def run():
        lane = start_v(jnp.arange(lanes))
        out_y = jnp.full((n + 1, 12), jnp.nan)  # row n: where idle lanes write
        out_k = jnp.zeros(n + 1, jnp.int32)
        out_ok = jnp.zeros(n + 1, bool)

        def cond(c):
            lane, *_ = c
            return jnp.any(lane[7] < n)

        def body(c):
            lane, ptr, out_y, out_k, out_ok, out_t = c
            active = lane[7] < n
            new = step_v(lane)
            lane = jax.tree_util.tree_map(
                lambda a, b: jnp.where(active.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, lane
            )
            reached = lane[0] >= t1
            done = active & (reached | (lane[6] >= settings.max_steps))
            slot = jnp.where(done, lane[7], n)
            out_y = out_y.at[slot].set(jax.vmap(form.from_internal, (0, None))(lane[2], params))
            out_k = out_k.at[slot].set(lane[6])
            out_ok = out_ok.at[slot].set(reached)
            out_t = out_t.at[slot].set(lane[1] - lane[0])

            def refill(args):
                lane, ptr = args
                nxt = ptr + jnp.cumsum(done) - 1
                fresh = start_v(jnp.where(done & (nxt < n), nxt, n))
                fresh_idx = jnp.where(done, jnp.where(nxt < n, nxt, n), lane[7])
                lane = jax.tree_util.tree_map(
                    lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), fresh, lane
                )
                lane = lane[:7] + (fresh_idx,)
                return lane, ptr + jnp.sum(done)

            lane, ptr = jax.lax.cond(jnp.any(done), refill, lambda a: a, (lane, ptr))
            return lane, ptr, out_y, out_k, out_ok, out_t

        c = jax.lax.while_loop(cond, body, (lane, jnp.asarray(lanes), out_y, out_k, out_ok, jnp.zeros(n + 1)))
        return c[2][:n], c[3][:n], c[4][:n], c[5][:n]

    return jax.jit(run)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--lanes", type=int, default=100)
    ap.add_argument("--workload", choices=("benign", "stiff"), default="benign")
    ap.add_argument("--solver", choices=("tsit5", "dopri8", "kvaerno5"), default="dopri8")
    args = ap.parse_args(argv)
    params, x0s, t1 = workload(args.workload, args.n)
    s = lb.Settings(solver=args.solver, rtol=1e-8, atol=1e-10, n_save=11, max_steps=500_000)
    s = s._replace(**SOLVER_SETTINGS[args.solver])
    x = jnp.asarray(x0s)
    f = persistent_lanes(x, params, t1, s, args.lanes)
    t = time.perf_counter()
    jax.block_until_ready(f())
    first = time.perf_counter() - t
    t = time.perf_counter()
    ys, ks, ok, _ = jax.block_until_ready(f())
    wall = time.perf_counter() - t
    # The same on two threads, each with half the samples (like sweep's two workers).
    w = lb.default_workers()
    parts = [persistent_lanes(x[i::w], params, t1, s, args.lanes) for i in range(w)]
    for g in parts:
        jax.block_until_ready(g())
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(w) as ex:
        t = time.perf_counter()
        list(ex.map(lambda g: jax.block_until_ready(g()), parts))
        wall_w = time.perf_counter() - t
    lb.sweep(x0s[: args.lanes], params, 1e-3, s, chunk_size=args.lanes, progress=False, workers=1)  # compile
    for nw in (1, w):
        t = time.perf_counter()
        res = lb.sweep(x0s, params, t1, s, chunk_size=args.lanes, progress=False, workers=nw)
        ws = time.perf_counter() - t
        steps = np.mean(res.num_steps)
        print(f"sweep, chunk {args.lanes}, {nw} worker(s): {args.n / ws:8.2f} traj/s ({steps:.0f} steps/traj)")
    print(
        f"persistent lanes ({args.lanes}, 1 thread): {args.n / wall:8.2f} traj/s "
        f"({np.mean(np.asarray(ks)):.0f} steps/traj; compile+first {first:.1f} s); all reached t1: {bool(np.all(ok))}"
    )
    print(f"persistent lanes ({args.lanes} per thread, {w} threads): {args.n / wall_w:8.2f} traj/s")
    m = min(args.n, 20)
    ref = np.array([np.asarray(lb.simulate(x0, params, t1, settings=s).x_end) for x0 in x0s[:m]])
    print(f"max |x_end − simulate's| over the first {m}: {np.max(np.abs(np.asarray(ys)[:m] - ref)):.1e}")


if __name__ == "__main__":
    main()
