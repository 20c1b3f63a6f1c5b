"""Study scripts run at small sizes."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))

import probe_integrators  # noqa: E402


def test_probe_integrators_small(capsys):
    args = ["--scenario", "1", "--t1", "2", "--max-steps", "3000", "--formulation", "barrier", "--config", "tight"]
    rows = probe_integrators.main(args)
    assert len(rows) == len(probe_integrators.TIGHT)
    labels = {r["label"] for r in rows}
    assert labels <= {"not_converged", "max_steps", "lyapunov_increase", "left_domain"}
    assert "label" in capsys.readouterr().out
