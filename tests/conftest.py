import os
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
# No persistent compilation cache in the home folder from tests (the CLI's default; its subprocesses inherit this).
os.environ["LBCS_CACHE_DIR"] = "off"
# The study scripts and their extended-precision reference (studies/mp_reference.py) import as modules.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))

import lbcs_jax  # noqa: E402

# The quick tier (README: `python -m pytest -q -m quick`): a few minutes on 2 cores for a newcomer's
# "does it work here": the equations, labels, certificates, one small sweep, one tuning step and the CLI.
# A file name maps to the tests of it in the tier (None: every test of the file); tests/test_docs.py
# checks that every name here is a test of its file.
QUICK = {
    "test_equations.py": None,
    "test_params.py": None,
    "test_docs.py": None,
    "test_simulate_labels.py": None,
    "test_simulate.py": [
        "test_easy_start_converges_with_nonincreasing_L",
        "test_step_cap_is_labelled_max_steps",
        "test_settings_check_themselves_when_built",
        "test_bad_settings_are_refused",
        "test_cli_simulate_writes_three_files",
        "test_cli_help_and_errors",
    ],
    "test_certify.py": [
        "test_certificate_of_scenario_1_settles_the_rest_claim",
        "test_certify_refuses_bad_input",
        "test_margin_floors_hold_on_random_states",
        "test_questions_on_a_hand_labelled_batch",
        "test_certify_cli_prints_and_writes_json",
    ],
    "test_sweep.py": [
        "test_sweep_rows_equal_simulate_one_by_one",
        "test_wilson_interval_known_values",
        "test_cli_sweep_writes_its_files",
    ],
    "test_tune.py": [
        "test_pack_unpack_round_trip",
        "test_one_tuning_step_descends_the_training_loss",
    ],
    "test_config_errors.py": ["test_usage_error_is_one_line", "test_help_documents_the_exit_codes"],
    "test_reprs.py": ["test_trajectory_repr_is_short", "test_cli_version"],
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        names = QUICK.get(item.path.name, ())
        if names is None or getattr(item, "originalname", item.name) in names:
            item.add_marker(pytest.mark.quick)


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module: one pytest process compiles hundreds of
    them, and holding them all once ended the suite in a segfault inside XLA's compiler (every module
    passes alone)."""
    yield
    jax.clear_caches()


@pytest.fixture(scope="session")
def sc1():
    return lbcs_jax.scenario(1)


@pytest.fixture(scope="session")
def sc2():
    return lbcs_jax.scenario(2)


def random_states(params, n, seed=0, tilt=0.5, vel_frac=0.9, pos_spread=30.0):
    """States inside D(L): positions around the target, tilted attitudes, velocities below the bounds."""
    rng = np.random.default_rng(seed)
    tau = np.asarray(params.target.tau)
    amax = np.asarray(params.limits.angle_max)
    vmax = np.asarray(params.limits.vel_max)
    pos = tau + rng.uniform(-pos_spread, pos_spread, (n, 3))
    ang = rng.uniform(-tilt, tilt, (n, 3)) * amax
    vel = rng.uniform(-vel_frac, vel_frac, (n, 6)) * vmax
    return np.concatenate([pos, ang, vel], axis=1)
