"""The paper's equations, one name each: ``import lbcs_jax as lb; lb.paper.lyapunov(x, p)``.

The functions are pure and jit-able and cite their equation in their docstring. Most take a
state ``x`` of shape (12,) ordered as ``STATE_NAMES`` (m, rad, m/s, rad/s) and a :class:`Params`;
``rotation_matrix``, ``transformation_matrix`` and ``thrust_directions`` take the angles (3,) only,
and ``plant(x, U, params)`` the inputs U (6,) too.

========================================  ==============================================
Paper                                     Function
========================================  ==============================================
eq. (1), (2): rotation, transformation    :func:`rotation_matrix`, :func:`transformation_matrix`
eq. (6): the quadrotor model              :func:`plant`, :func:`thrust_directions`
eq. (7)–(10): attractive potentials       :func:`target_error`, :func:`target_attraction`, :func:`posture_arms`,
                                          :func:`posture_stabilisation`,
                                          :func:`velocity_attraction`, :func:`attractive_potential`
eq. (11)–(19): barriers                   :func:`angle_barriers`, :func:`velocity_barriers`
eq. (20), (21): L and G                   :func:`lyapunov`, :func:`auxiliary`, :func:`barrier_sum`
section IV-A: the domain D(L)             :func:`domain_margins`, :func:`in_domain`
eq. (22), section IV-B: f_i, g_i          :func:`lyapunov_partials` (a :class:`Partials`)
eq. (23)–(28), (31): the closed loop      :func:`commanded_accelerations`, :func:`closed_loop`
eq. (29): L̇ = −Σ δ_i vel_i²               :func:`lyapunov_rate`; ∇L by autodiff: :func:`lyapunov_grad`
eq. (30): the virtual inputs              :func:`controls`, :func:`controls_defined`
========================================  ==============================================

The names are re-exported from :mod:`lbcs_jax.model`, :mod:`lbcs_jax.lyapunov`,
:mod:`lbcs_jax.controller` and :mod:`lbcs_jax.params` (``STATE_NAMES``, ``CONTROL_NAMES``), where
they are defined.
"""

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
from .params import CONTROL_NAMES, STATE_NAMES

__all__ = [
    "CONTROL_NAMES",
    "Partials",
    "STATE_NAMES",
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
    "plant",
    "posture_arms",
    "posture_stabilisation",
    "rotation_matrix",
    "target_attraction",
    "target_error",
    "thrust_directions",
    "transformation_matrix",
    "velocity_attraction",
    "velocity_barriers",
]
