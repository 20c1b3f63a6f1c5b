"""Prototype: scenario 1 over 0–300 s with the lateral motion inside a small ball around the target
replaced by the mirror law (docs/numerics.md, section 2) — the "averaged lateral model switched on
only inside the crossing" route of issue 19, before it becomes a solver mode.

Outside the ball |e| ≤ r_switch the closed loop is integrated in full (crossing solver, barrier
coordinates). On entry the lateral state (e_x, e_y, η_v, η_w) is set aside, and the rest (the
vertical channel and the attitude) is integrated with the lateral channels held at rest (their
rates zeroed). Where the ball is left, the lateral state is put back as the time-reversal image of
the entry state (e_x, e_y kept, η_v, η_w negated). That state has the entry's lateral energy at
(nearly) the same G, which is what the mirror law prescribes, and *a* phase: the true phase after a
close crossing is not determined by anything yet. It applies to vertical passages at the speed bound only (the
law's premise); a lateral approach or a bent passage raises. The vertical channel is compared with the full
integration (``--reference``, an ``lbcs reproduce`` scenario1.npz) and the lateral energies with
the law (docs/numerics.md, section 4, has the measured run).

    python studies/mirror_crossing.py --reference out_reproduce/scenario1.npz
    python studies/mirror_crossing.py --t1 90            # to just past the first crossing
"""

import argparse
import json
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

import lbcs_jax as lb
from lbcs_jax import crossing
from lbcs_jax.cli import enable_compile_cache
from lbcs_jax.formulation import FORMULATIONS
from lbcs_jax.mirror import lateral_energies

jax.config.update("jax_enable_x64", True)
FORM = FORMULATIONS["barrier"]
LATERAL = np.array([0, 1, 6, 7])  # e_x, e_y, η_v, η_w


# Inside the ball the lateral channels are held at rest: their rates are zeroed, so that the arms'
# coupling (l) cannot re-excite a relay there (with it, the ball still costs ≈ 6e5 steps).
FROZEN = FORM._replace(vector_field=lambda y, p: FORM.vector_field(y, p).at[LATERAL].set(0.0))


@partial(jax.jit, static_argnames=("frozen", "rtol", "atol", "max_steps"))
def _segment(y0, params, ts, *, frozen, rtol, atol, max_steps):
    form = FROZEN if frozen else FORM
    return crossing.solve(y0, params, form, ts, rtol=rtol, atol=atol, max_steps=max_steps)


def _radial(y, params):
    """(distance to the target, its rate) at the internal state y."""
    e = np.asarray(y[:3])
    vel = np.asarray(params.limits.vel_max)[:3] * np.tanh(np.asarray(y[6:9]))
    d = float(np.linalg.norm(e))
    return d, float(e @ vel) / d


def mirrored_run(
    params, y0, t1, *, r_switch=0.1, rtol=1e-8, atol=1e-10, chunk=0.5, n_chunk=6, max_steps=20_000_000, zero_exit=False
):
    """Integrate from y0 (internal, t = 0) to t1 with the mirror model inside r_switch.

    ``zero_exit`` puts the lateral state back as zero instead (a control run). Raises where a passage
    is not straight at constant speed (the model's premise).

    Returns:
        dict with ts (n,), ys (n, 12) internal states (lateral set aside inside the ball), inside (n,)
        bool, crossings (list of dicts: t_in, t_out, lateral energies at entry and exit), steps.
    """
    kw = dict(rtol=rtol, atol=atol, max_steps=max_steps)
    t, y = 0.0, jnp.asarray(y0)
    ts_all, ys_all, inside_all, events, steps = [0.0], [np.asarray(y)], [False], [], 0

    def run(y, t_a, t_b, inside):
        nonlocal steps
        ts = jnp.linspace(t_a, t_b, n_chunk)
        ts_s, ys_s, t_end, y_end, code, st, _ = _segment(y, params, ts, frozen=inside, **kw)
        steps += int(st[0])
        if int(code) != 0:
            raise RuntimeError(f"segment [{t_a:.6g}, {t_b:.6g}] s stopped at {float(t_end):.9g} s (code {int(code)})")
        ts_all.extend(np.asarray(ts_s)[1:].tolist())
        ys_all.extend(np.asarray(ys_s)[1:])
        inside_all.extend([inside] * (n_chunk - 1))
        return y_end

    while t < t1 - 1e-12:
        d, rate = _radial(y, params)
        t_next = min((np.floor(t / chunk + 1e-9) + 1) * chunk, t1)  # back on the chunk grid after a ball
        if rate < 0 and d > r_switch and t + (d - r_switch) / -rate < t_next:
            t_in = t + (d - r_switch) / -rate
            y_in = run(y, t, t_in, False)
            rho = float(np.hypot(y_in[0], y_in[1]))
            if rho > 0.1 * r_switch:
                raise RuntimeError(
                    f"the approach at {t_in:.6g} s is not vertical (lateral offset {rho:.3g} m at "
                    f"{r_switch:g} m from the target): the model does not apply"
                )
            e_in = lateral_energies(y_in, params)
            y_r = y_in.at[LATERAL].set(0.0)
            d_in, rate_in = _radial(y_r, params)
            t_out = min(t_in + 2 * d_in / -rate_in, t1)  # the vertical speed sits at its bound
            y_r = run(y_r, t_in, t_out, True)
            d_out, rate_out = _radial(y_r, params)
            if t_out < t1 and not (abs(d_out - d_in) <= 1e-6 * d_in and rate_out > 0):
                raise RuntimeError(
                    f"the passage through the ball at {t_in:.6g} s is not straight at constant speed "
                    f"(distance {d_in:.6g} m in, {d_out:.6g} m out, radial rate {rate_out:.3g} m/s): "
                    "the model does not apply"
                )
            mirror = jnp.asarray(y_in)[LATERAL] * jnp.array([1.0, 1.0, -1.0, -1.0]) * (0.0 if zero_exit else 1.0)
            y = y_r.at[LATERAL].set(mirror)
            e_out = lateral_energies(y, params)
            events.append(
                {
                    "t_in": t_in,
                    "t_out": t_out,
                    "distance_in": d_in,
                    "distance_out": _radial(y_r, params)[0],
                    "lateral_energy_in": np.asarray(e_in).tolist(),
                    "lateral_energy_out": np.asarray(e_out).tolist(),
                }
            )
            t = t_out
        else:
            y = run(y, t, t_next, False)
            t = t_next
    return dict(
        ts=np.asarray(ts_all),
        ys=np.asarray(ys_all),
        inside=np.asarray(inside_all),
        crossings=events,
        steps=steps,
    )


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=int, choices=(1, 2), default=1)
    ap.add_argument("--angle-max", type=float, nargs=3, help="(phi_max, theta_max, psi_max), rad (default Table 1's)")
    ap.add_argument("--zero-exit", action="store_true", help="control run: put the lateral state back as zero")
    ap.add_argument("--t1", type=float, default=300.0)
    ap.add_argument("--r-switch", type=float, default=0.1, help="ball radius of the mirror model, m (default 0.1)")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--reference", help="an lbcs reproduce scenario1.npz to compare the vertical channel with")
    ap.add_argument("--out", help="write the summary JSON here")
    args = ap.parse_args(argv)
    enable_compile_cache()  # the CLI's (LBCS_CACHE_DIR): a rerun does not compile again
    sc = lb.scenario(args.scenario, **({"angle_max": tuple(args.angle_max)} if args.angle_max else {}))
    p = sc.params
    y0 = FORM.to_internal(jnp.asarray(sc.x0), p)
    t = time.perf_counter()
    res = mirrored_run(p, y0, args.t1, r_switch=args.r_switch, rtol=args.rtol, atol=args.atol, zero_exit=args.zero_exit)
    wall = time.perf_counter() - t
    summary = {"t1": args.t1, "r_switch": args.r_switch, "steps": res["steps"], "wall_s": wall}
    summary["crossings"] = res["crossings"]
    L = np.asarray(jax.vmap(FORM.lyapunov, (0, None))(jnp.asarray(res["ys"]), p))
    summary["L0"], summary["L_end"] = float(L[0]), float(L[-1])
    head = f"scenario {args.scenario}, 0–{args.t1:g} s, mirror model inside {args.r_switch:g} m"
    print(f"{head}: {res['steps']} steps, {wall:.1f} s")
    for c in res["crossings"]:
        print(
            f"  ball {c['t_in']:.6f} → {c['t_out']:.6f} s; lateral energy in {np.round(c['lateral_energy_in'], 4)}"
            f" out {np.round(c['lateral_energy_out'], 4)}"
        )
    if args.reference:
        ref = np.load(args.reference)
        ts_r, ys_r = ref["ts"], ref["ys_internal"]
        common = np.intersect1d(np.round(res["ts"], 9), np.round(ts_r, 9))
        ia = np.searchsorted(np.round(res["ts"], 9), common)
        ib = np.searchsorted(np.round(ts_r, 9), common)
        dz = np.abs(res["ys"][ia, 2] - ys_r[ib, 2])
        summary["vertical_max_diff_m"] = float(np.max(dz))
        summary["vertical_diff_at"] = {f"{tt:g}": float(d) for tt, d in zip(common[::500], dz[::500], strict=True)}
        print(
            f"  vertical channel against the full integration: max |Δe3| = {np.max(dz):.3g} m over {common.size} times"
        )
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
