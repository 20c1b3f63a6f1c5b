"""The outputs that matter are bit for bit what ``tests/data/fingerprints.json`` recorded: the Table 1
ROA sweep config, ``lbcs simulate --scenario 1``, a short reproduce run, two tuning steps and the
benchmark's workloads through each engine (tests/output_fingerprints.py). A refactor that moves one
bit of them fails here; a deliberate behaviour change regenerates the file and says why."""

import json

import numpy as np
import output_fingerprints as fp
import pytest

RECORDED = json.loads(fp.DATA.read_text())
SAME_MACHINE = RECORDED["machine"] == fp.machine()


def _without_bits(d):
    """The labels and step counts alone (another machine's XLA may round differently)."""
    if isinstance(d, dict):
        return {k: _without_bits(v) for k, v in d.items() if not k.endswith("sha256")}
    return d


@pytest.mark.slow
@pytest.mark.parametrize("name", list(fp.WORKLOADS))
def test_outputs_are_the_recorded_bits(name):
    got, want = fp.WORKLOADS[name](), RECORDED["outputs"][name]
    if SAME_MACHINE:
        assert got == want, f"{name}: the outputs moved (regenerate only for a deliberate change)"
    else:
        assert _without_bits(got) == _without_bits(want), f"{name}: labels or steps moved"


def test_a_digest_sees_one_bit_and_the_shape():
    """The fingerprint itself: one ulp of one value, or the same bytes in another shape, change it."""
    a = np.linspace(0.0, 1.0, 6)
    b = a.copy()
    b[3] = np.nextafter(b[3], 2.0)
    assert fp.digest(a) != fp.digest(b)
    assert fp.digest(a) != fp.digest(a.reshape(2, 3))
    assert fp.digest(a) == fp.digest(a.copy())
