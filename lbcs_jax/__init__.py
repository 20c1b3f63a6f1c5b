"""lbcs_jax: the Lyapunov-based Control Scheme for quadrotors (Raj, Raghuwaiya, Vanualailai,
IEEE Access 2020) as pure, jit-able JAX functions, with honest closed-loop simulation.

Importing this package switches JAX to float64 (``jax_enable_x64``): the paper's closed
loop is not computable in float32 (docs/paper-notes.md).

The top level holds the entry points; the paper's equations are in :mod:`lbcs_jax.paper`
(``lb.paper.lyapunov``, ``lb.paper.closed_loop``, …). Everything else is imported from the
module that defines it, e.g. ``from lbcs_jax.sweep import roa_summary, wilson_interval``,
``from lbcs_jax.certify import modes, trap_radius``, ``from lbcs_jax.tune import evaluate``,
``from lbcs_jax.robust_tune import sample_implementations``,
``from lbcs_jax.params import Gains, validate_state``, ``from lbcs_jax.shard import run_shard``.
"""

from . import paper
from .certify import Certificate, certify
from .implementation import Implementation
from .one_run import simulate
from .params import Params, make_params, scenario
from .robust_tune import tune_robust
from .sampled import simulate_implemented
from .simulate import OUTCOMES, Settings, Trajectory, simulate_batchable
from .sweep import SweepResult, place, roa_summary, sample_box, sweep
from .tune import TuneResult, tune

__version__ = "0.1.0"

__all__ = [
    "Certificate",
    "Implementation",
    "OUTCOMES",
    "Params",
    "Settings",
    "SweepResult",
    "Trajectory",
    "TuneResult",
    "certify",
    "make_params",
    "paper",
    "place",
    "sample_box",
    "roa_summary",
    "scenario",
    "simulate",
    "simulate_batchable",
    "simulate_implemented",
    "sweep",
    "tune",
    "tune_robust",
]
