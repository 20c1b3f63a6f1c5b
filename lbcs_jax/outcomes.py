"""Outcome labels of a trajectory and the integrators' result codes, shared by every engine.

The lowest module of the numerics: :mod:`lbcs_jax.simulate`, the engines, the sweep's rows and
questions and :mod:`lbcs_jax.plotting` read the labels from here, so that none of them has to import
another to name an outcome.
"""

import diffrax
import jax

OUTCOMES = (
    "converged",
    "not_converged",
    "left_domain",
    "lyapunov_increase",
    "max_steps",
    "nonfinite",
    "solver_failed",
    "unresolved",
)
"""Outcome labels, indexed by :attr:`~lbcs_jax.Trajectory.outcome`; docs/guide.md defines each."""
CONVERGED, NOT_CONVERGED, LEFT_DOMAIN, LYAPUNOV_INCREASE, MAX_STEPS, NONFINITE, SOLVER_FAILED, UNRESOLVED = range(8)


def result_code(result) -> jax.Array:
    """The integer code of a diffrax ``RESULTS`` item (an int32 array, traced under ``jit``).

    Why: a trajectory stores diffrax's code as a plain integer (``solver_result``), and the crossing
    solver and the lane engines write the same codes. A ``RESULTS`` item is an equinox module, so a
    pytree whose one leaf is that code: read it through the pytree interface, not an attribute.
    """
    (code,) = jax.tree_util.tree_leaves(result)
    return code


SUCCESSFUL = int(result_code(diffrax.RESULTS.successful))
"""diffrax's code of a run that reached t1."""
MAX_STEPS_REACHED = int(result_code(diffrax.RESULTS.max_steps_reached))
"""diffrax's code of a run stopped by its step cap."""
EVENT_OCCURRED = int(result_code(diffrax.RESULTS.event_occurred))
"""diffrax's code of a run stopped by its stop condition (outside D(L) or non-finite)."""
