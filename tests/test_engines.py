"""The engine interface: one integrator per solver name (lbcs_jax.integrators), one persistent-lane engine
per integrator family (lbcs_jax.engines), and no module that decides how to integrate by a solver's name.

The outputs through the interface are checked bit for bit against the recording made before it existed
(tests/test_fingerprints.py); these tests check the registry and the rule that picks an engine, and read
the package's source for name dispatch.
"""

import ast
from pathlib import Path

import diffrax
import pytest

import lbcs_jax as lb
from lbcs_jax import crossing
from lbcs_jax.engines import LANE_ENGINES, CrossingLanes, DiffraxLanes, lane_engine
from lbcs_jax.integrators import (
    CROSSING_SOLVERS,
    INTEGRATORS,
    SOLVER_NAMES,
    CrossingIntegrator,
    DiffraxIntegrator,
    integrator_of,
    make_solver,
)

ROOT = Path(__file__).resolve().parents[1] / "lbcs_jax"
NAME_LISTS = {"CROSSING_SOLVERS", "IMPLICIT_SOLVERS", "SOLVERS"}
REGISTRY = "integrators.py"  # the one module where a solver name becomes a method


def test_every_solver_name_has_its_integrator_in_the_historical_order():
    """Catches a solver dropped from the registry, a name mapped to the wrong family or tableau, or a
    reordered SOLVER_NAMES (the CLI's --solver choices and error messages list it)."""
    assert SOLVER_NAMES == ("dopri5", "dopri8", "kvaerno3", "kvaerno5", "tsit5", "sundman_dp5", "sundman_dp8")
    assert CROSSING_SOLVERS == ("sundman_dp5", "sundman_dp8")
    for name in ("dopri5", "dopri8", "kvaerno3", "kvaerno5", "tsit5"):
        i = INTEGRATORS[name]
        assert isinstance(i, DiffraxIntegrator) and i.reverse_differentiable
        assert i.implicit == name.startswith("kvaerno")
        assert type(make_solver(lb.Settings(solver=name))) is getattr(diffrax, name.capitalize())
    for k in ("dp5", "dp8"):
        i = INTEGRATORS[f"sundman_{k}"]
        assert isinstance(i, CrossingIntegrator) and not i.implicit and not i.reverse_differentiable
        assert i.tableau is crossing.TABLEAUS[k]
        assert i.lateral_modes == ("full", "mirror")
    assert repr(INTEGRATORS["tsit5"]) == "DiffraxIntegrator(Tsit5)"
    assert repr(INTEGRATORS["sundman_dp8"]) == "CrossingIntegrator(sundman_dp8)"


@pytest.mark.parametrize(
    "settings, engine",
    [
        (dict(solver="tsit5"), DiffraxLanes),
        (dict(solver="kvaerno5", formulation="natural"), DiffraxLanes),
        (dict(solver="sundman_dp5"), CrossingLanes),
        (dict(solver="sundman_dp8", formulation="physical"), CrossingLanes),
        (dict(solver="sundman_dp5", lateral="mirror"), type(None)),
    ],
)
def test_the_lane_engine_is_the_integrators_and_the_mirror_model_has_none(settings, engine):
    """Catches the crossing lanes taken for the mirror model (whose balls they do not integrate), a diffrax
    solver sent to the crossing lanes, or an engine list in which a later engine is never reached."""
    s = lb.Settings(**settings)
    assert type(lane_engine(s)) is engine
    assert sum(e.fits(s) for e in LANE_ENGINES) == (engine is not type(None))


def test_only_the_crossing_lanes_narrow_and_the_others_finish_in_their_first_phase():
    """Catches a diffrax lane engine that reports a pending sample (the sweep would compile a second
    phase it does not have) or crossing lanes that never narrow (their straggler width never runs)."""
    d, c = DiffraxLanes(), CrossingLanes()
    assert not d.narrows(16, 256) and not d.pending("carry", 3) and d.rest(0, 0, 0, 0, carry="c", lanes=4) == "c"
    assert d.trajectories(None, 1.0, None, "tr") == "tr"
    assert c.narrows(16, 256) and not c.narrows(2, 256)


def test_settings_refuse_what_their_integrator_cannot_run():
    """Catches a check lost in the move to the integrators: the mirror model with a diffrax solver or in
    physical coordinates, a crossing solver in the paper's natural coordinates."""
    with pytest.raises(ValueError, match=r"lateral='mirror' needs a crossing solver \(sundman_dp5, sundman_dp8\)"):
        lb.Settings(solver="tsit5", lateral="mirror")
    with pytest.raises(ValueError, match="needs error coordinates"):
        lb.Settings(formulation="natural", solver="sundman_dp5")
    with pytest.raises(ValueError, match="mirror law is not derived"):
        lb.Settings(formulation="physical", solver="sundman_dp5", lateral="mirror")
    assert integrator_of(lb.Settings(formulation="natural")) is INTEGRATORS["kvaerno5"]


def name_dispatch(source: str, module: str = "m") -> list:
    """Comparisons of a ``.solver`` attribute with a solver name or a list of names, in ``source``: the
    string dispatch the registry replaces (``solver == DEFAULT_SOLVER[...]`` and the name check against
    SOLVER_NAMES are not dispatch)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Compare):
            continue
        sides = [node.left, *node.comparators]
        if not any(isinstance(x, ast.Attribute) and x.attr == "solver" for x in sides):
            continue
        named = any(isinstance(x, ast.Constant) and isinstance(x.value, str) for x in sides)
        listed = any(isinstance(x, ast.Name) and x.id in NAME_LISTS for x in sides)
        if named or listed:
            found.append(f"{module}:{node.lineno} {ast.unparse(node)}")
    return found


def test_the_name_dispatch_reader_sees_each_form():
    """A reader that cannot fail would pass any package: each form of dispatch, planted, is found."""
    planted = [
        "if s.solver in CROSSING_SOLVERS: pass",
        "x = settings.solver not in IMPLICIT_SOLVERS",
        "y = a.solver == 'tsit5'",
        "z = 'sundman_dp5' != self.solver",
    ]
    for src in planted:
        assert name_dispatch(src), src
    assert name_dispatch("ok = s.solver in SOLVER_NAMES or s.solver == DEFAULT_SOLVER.get(f)") == []


def test_no_module_outside_the_registry_dispatches_on_a_solver_name():
    """Catches a new ``if settings.solver in CROSSING_SOLVERS`` in simulate, the sweep, tune or reproduce:
    what differs between integrators is a method or attribute of :func:`integrator_of`'s result."""
    found = []
    for path in sorted(ROOT.glob("*.py")):
        if path.name != REGISTRY:
            found += name_dispatch(path.read_text(), path.name)
    assert found == []
