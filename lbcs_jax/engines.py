"""How many starts are integrated at once: one interface (:class:`LaneEngine`) for the persistent-lane
engines, and the rule (:func:`lane_engine`) that picks one for a :class:`~lbcs_jax.Settings`.

A sweep's chunk of starts runs either as one vmapped :func:`~lbcs_jax.simulate_batchable` (in groups
of ``lanes`` samples, each group waiting for its own slowest sample: :mod:`lbcs_jax.chunk_rows`) or in
persistent lanes, each lane refilled with the next sample when its own is done:

- :class:`DiffraxLanes` (:func:`lbcs_jax.lanes.lane_solve`): the diffrax integrators;
- :class:`CrossingLanes` (:mod:`lbcs_jax.crossing_lanes`): the crossing integrators with
  ``lateral="full"``; its lanes narrow for the last samples, and the run can be split in two phases
  (the widest width, then the rest only when a sample is still running) so that the narrower widths
  compile only when needed.

The mirror model (the crossing integrators with ``lateral="mirror"``) has no lane engine: its balls
are integrated in vmapped groups. An engine is chosen by the type of the settings' integrator
(:func:`~lbcs_jax.integrators.integrator_of`), never by a solver name.
"""

import abc

from . import crossing_lanes
from .integrators import CrossingIntegrator, DiffraxIntegrator, integrator_of
from .lanes import lane_solve as diffrax_lane_solve
from .params import Params
from .trajectory import Trajectory


class LaneEngine(abc.ABC):
    """Integrate the starts ``x0s`` (n, 12) with per-sample parameters to ``t1`` in ``lanes`` persistent
    lanes and label each (pure, jit-able; ``settings`` and ``lanes`` static).

    Every engine can run in two phases: :meth:`widest` returns a carry and :meth:`pending` says whether a
    sample is still running; then :meth:`rest` finishes it and :meth:`trajectories` labels it. An engine
    that does not narrow finishes in :meth:`widest` (the defaults), so a caller runs every engine alike.
    """

    @abc.abstractmethod
    def fits(self, settings) -> bool:
        """Whether this engine integrates ``settings``."""

    @abc.abstractmethod
    def solve(self, x0s, params_batch: Params, t1, settings, *, lanes: int, n_valid=None) -> Trajectory:
        """The labelled trajectories (leading axis n) of every start; rows from ``n_valid`` on are padding."""

    def narrows(self, lanes: int, n: int) -> bool:
        """Whether a chunk of ``n`` samples in ``lanes`` lanes runs narrower lanes after :meth:`widest`."""
        return False

    def widest(self, x0s, params_batch: Params, t1, settings, *, lanes: int, n_valid=None):
        """The first phase's carry (default: the finished trajectories)."""
        return self.solve(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid)

    def pending(self, carry, n_valid):
        """Whether a sample of ``carry`` is still running (default: never)."""
        return False

    def rest(self, x0s, params_batch: Params, t1, settings, *, carry, lanes: int, n_valid=None):
        """``carry`` of :meth:`widest` with every sample done (default: as it is)."""
        return carry

    def trajectories(self, params_batch: Params, t1, settings, carry) -> Trajectory:
        """The labelled trajectories of a finished ``carry`` (default: the carry itself)."""
        return carry


class DiffraxLanes(LaneEngine):
    """:func:`lbcs_jax.lanes.lane_solve`: diffrax's step API in persistent lanes."""

    def __repr__(self) -> str:
        return "DiffraxLanes()"

    def fits(self, settings) -> bool:
        return isinstance(integrator_of(settings), DiffraxIntegrator)

    def solve(self, x0s, params_batch: Params, t1, settings, *, lanes: int, n_valid=None) -> Trajectory:
        return diffrax_lane_solve(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid)


class CrossingLanes(LaneEngine):
    """:mod:`lbcs_jax.crossing_lanes`: the crossing integrator in persistent lanes that narrow for the last
    samples (``lateral="full"`` only)."""

    def __repr__(self) -> str:
        return "CrossingLanes()"

    def fits(self, settings) -> bool:
        return isinstance(integrator_of(settings), CrossingIntegrator) and settings.lateral == "full"

    def solve(self, x0s, params_batch: Params, t1, settings, *, lanes: int, n_valid=None) -> Trajectory:
        return crossing_lanes.lane_solve(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid)

    def narrows(self, lanes: int, n: int) -> bool:
        return len(crossing_lanes.widths(min(lanes, n))) > 1

    def widest(self, x0s, params_batch: Params, t1, settings, *, lanes: int, n_valid=None):
        return crossing_lanes.lane_solve_widest(x0s, params_batch, t1, settings, lanes=lanes, n_valid=n_valid)

    def pending(self, carry, n_valid):
        return crossing_lanes.pending(carry, n_valid)

    def rest(self, x0s, params_batch: Params, t1, settings, *, carry, lanes: int, n_valid=None):
        return crossing_lanes.lane_solve_rest(
            x0s, params_batch, t1, settings, carry=carry, lanes=lanes, n_valid=n_valid
        )

    def trajectories(self, params_batch: Params, t1, settings, carry) -> Trajectory:
        return crossing_lanes.lane_trajectories(params_batch, t1, settings, carry)


LANE_ENGINES = (DiffraxLanes(), CrossingLanes())
"""The persistent-lane engines, in the order :func:`lane_engine` tries them."""


def lane_engine(settings) -> LaneEngine | None:
    """The persistent-lane engine that integrates ``settings`` (:data:`LANE_ENGINES`), or ``None``: the
    mirror model, whose balls are not in lanes, runs in vmapped groups."""
    return next((e for e in LANE_ENGINES if e.fits(settings)), None)
