"""lbcs_jax: the Lyapunov-based Control Scheme for quadrotors (Raj, Raghuwaiya, Vanualailai,
IEEE Access 2020) as pure, jit-able JAX functions, with honest closed-loop simulation.

Importing this package switches JAX to float64 (``jax_enable_x64``): the paper's closed
loop is not computable in float32 (docs/paper-notes.md).
"""

from ._precision import require_x64
from .controller import (
    Partials,
    closed_loop,
    commanded_accelerations,
    controls,
    controls_defined,
    lyapunov_partials,
)
from .lyapunov import (
    angle_barriers,
    attractive_potential,
    auxiliary,
    barrier_sum,
    domain_margins,
    in_domain,
    lyapunov,
    lyapunov_grad,
    lyapunov_rate,
    posture_arms,
    posture_stabilisation,
    target_attraction,
    target_error,
    velocity_attraction,
    velocity_barriers,
)
from .model import plant, rotation_matrix, thrust_directions, transformation_matrix
from .params import (
    CONTROL_NAMES,
    STATE_NAMES,
    Gains,
    Limits,
    Params,
    Physical,
    Scenario,
    Target,
    make_params,
    scenario,
    validate_params,
    validate_state,
)
from .simulate import OUTCOMES, SOLVERS, Settings, Trajectory, simulate, simulate_batchable

__version__ = "0.1.0"

__all__ = [
    "CONTROL_NAMES",
    "OUTCOMES",
    "SOLVERS",
    "STATE_NAMES",
    "Gains",
    "Limits",
    "Params",
    "Partials",
    "Physical",
    "Scenario",
    "Settings",
    "Target",
    "Trajectory",
    "angle_barriers",
    "attractive_potential",
    "auxiliary",
    "barrier_sum",
    "closed_loop",
    "commanded_accelerations",
    "controls",
    "controls_defined",
    "domain_margins",
    "in_domain",
    "lyapunov",
    "lyapunov_grad",
    "lyapunov_partials",
    "lyapunov_rate",
    "make_params",
    "plant",
    "posture_arms",
    "posture_stabilisation",
    "require_x64",
    "rotation_matrix",
    "scenario",
    "simulate",
    "simulate_batchable",
    "target_attraction",
    "target_error",
    "thrust_directions",
    "transformation_matrix",
    "validate_params",
    "validate_state",
    "velocity_attraction",
    "velocity_barriers",
]
