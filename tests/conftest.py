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
