"""Matplotlib figures of trajectories (headless-safe: uses the Agg backend via Figure)."""

import numpy as np
from matplotlib.figure import Figure

from .params import Params
from .simulate import Trajectory


def plot_trajectory(traj: Trajectory, params: Params, title: str = "") -> Figure:
    """Overview figure: 3-D path, position error, attitude, velocities and L(t).

    Args:
        traj: an unbatched :class:`~lbcs_jax.Trajectory`.
        params: the parameters it was simulated with (for the target and bounds).
        title: figure title; the outcome label is appended.

    Returns:
        A matplotlib ``Figure`` (save it with ``fig.savefig(path)``).
    """
    v = np.asarray(traj.valid)
    ts = np.asarray(traj.ts)[v]
    xs = np.asarray(traj.xs)[v]
    L = np.asarray(traj.L)[v]
    tau = np.asarray(params.target.tau)
    vmax = np.asarray(params.limits.vel_max)
    fig = Figure(figsize=(13, 8), layout="constrained")
    fig.suptitle(f"{title}  outcome: {traj.label}".strip())
    ax = fig.add_subplot(2, 3, 1, projection="3d")
    ax.plot(xs[:, 0], xs[:, 1], xs[:, 2], color="c")
    ax.scatter(*tau, color="r", marker="*", s=80, label="target")
    ax.scatter(*xs[0, :3], color="k", marker="o", label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)

    ax = fig.add_subplot(2, 3, 2)
    for k, name in enumerate(("x", "y", "z")):
        ax.semilogy(ts, np.maximum(np.abs(xs[:, k] - tau[k]), 1e-15), label=f"|{name} − τ{k + 1}|")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (m, floored at 1e-15)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 3)
    for k, name in enumerate(("φ", "θ", "ψ")):
        ax.plot(ts, xs[:, 3 + k], label=name, color="rgb"[k])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("attitude (rad)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 4)
    for k, name in enumerate(("v", "w", "u")):
        ax.plot(ts, xs[:, 6 + k], label=name)
    ax.axhline(vmax[2], color="0.5", ls=":", lw=1)
    ax.axhline(-vmax[2], color="0.5", ls=":", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("translational velocity (m/s)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 5)
    for k, name in enumerate(("v", "w", "u")):
        ax.semilogy(ts, np.maximum(1 - np.abs(xs[:, 6 + k]) / vmax[k], 1e-17), label=f"1 − |{name}|/{name}max")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("relative margin to the velocity bound")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 3, 6)
    ax.semilogy(ts, L)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("L (eq. 20)")
    return fig
