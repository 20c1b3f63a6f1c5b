"""One run, ideal or as flown: ``lb.simulate(x0, params, t1)`` integrates the paper's closed loop
(:func:`lbcs_jax.simulate.simulate`); with ``implementation=`` it flies eq. (30) under that
:class:`~lbcs_jax.Implementation` (:func:`lbcs_jax.sampled.simulate_implemented`).

This module sits above both so that neither imports the other's entry point: the implemented loop
hands the ideal ``Implementation()`` to the ideal simulation itself.
"""

from .implementation import Implementation
from .sampled import DEFAULT_METHOD, DEFAULT_SUBSTEPS, ImplementedRun, simulate_implemented
from .simulate import Trajectory
from .simulate import simulate as simulate_ideal


def simulate(
    x0,
    params,
    t1: float = 300.0,
    *,
    implementation: Implementation | None = None,
    method: str | None = None,
    substeps: int | None = None,
    **options,
) -> Trajectory | ImplementedRun:
    """Integrate the closed loop from ``x0`` and label the outcome; with ``implementation``, as flown.

    Args:
        x0: initial state (12,) strictly inside D(L), eq. (5) order, SI units.
        params: :class:`~lbcs_jax.Params`, e.g. ``scenario(1).params`` (the controller's, with an
            implementation: the plant's are these with its mismatch factors).
        t1: final time, s.
        implementation: ``None`` (default): the paper's ideal loop, continuous control with unbounded
            inputs (:func:`lbcs_jax.simulate.simulate`; ``options`` are its ``t0``, ``settings``,
            ``verify`` and setting overrides). An :class:`~lbcs_jax.Implementation`: sampled-data
            control, rotor limits, mismatch, wind and noise (:func:`lbcs_jax.sampled.simulate_implemented`;
            ``options`` may hold ``settings`` only).
        method, substeps: with ``implementation``, the fixed-step Runge–Kutta integration between
            samples (default :data:`~lbcs_jax.sampled.DEFAULT_METHOD`, one step per period).

    Returns:
        A :class:`~lbcs_jax.Trajectory` for the ideal loop, an :class:`~lbcs_jax.sampled.ImplementedRun`
        with an implementation (its labels include ``violated``); ``.label`` is the outcome either way.

    Raises:
        ValueError: as the function it calls, and for options that belong to the other loop.
    """
    if implementation is None:
        if method is not None or substeps is not None:
            raise ValueError("method and substeps are the implemented loop's: pass implementation=")
        return simulate_ideal(x0, params, t1, **options)
    extra = sorted(set(options) - {"settings"})
    if extra:
        raise ValueError(f"with implementation=, simulate takes settings only, not {', '.join(extra)}")
    return simulate_implemented(
        x0,
        params,
        t1,
        implementation=implementation,
        settings=options.get("settings"),
        method=DEFAULT_METHOD if method is None else method,
        substeps=DEFAULT_SUBSTEPS if substeps is None else substeps,
    )
