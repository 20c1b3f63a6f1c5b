"""Fingerprints of the outputs that matter, recorded before a refactor and compared after it.

Each workload is small and runs one engine through its public entry point: the Table 1 ROA sweep config
(crossing lanes, verified), ``lbcs simulate --scenario 1`` (crossing solver + mirror model over 300 s),
a short ``lbcs reproduce`` run, a tuning run of two steps, and the benchmark's workloads at small n
(diffrax vmapped groups and lanes, the crossing solver's vmapped groups and lanes, the mirror model). A
fingerprint is the SHA-256 of every output array's bytes, so a refactor that moves one bit shows.

``tests/data/fingerprints.json`` holds them with the machine they were recorded on (XLA's rounding
may differ on another CPU or JAX version); there, ``tests/test_fingerprints.py`` compares the labels
and step counts recorded beside them instead. Regenerate after a deliberate behaviour change:

    python tests/output_fingerprints.py --write
"""

import hashlib
import json
import platform
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "fingerprints.json"


def machine() -> dict:
    """What the bits depend on besides the code: CPU, Python and the numerical libraries."""
    cpu = platform.processor()
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    libs = {k: version(k) for k in ("jax", "jaxlib", "numpy", "diffrax", "equinox", "optax")}
    return {"cpu": cpu, "machine": platform.machine(), "python": platform.python_version(), **libs}


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _rows(res) -> dict:
    """A SweepResult's fingerprint and the labels and steps beside it."""
    return {
        "sha256": digest(*res),
        "outcome": np.asarray(res.outcome).tolist(),
        "num_steps": np.asarray(res.num_steps).tolist(),
    }


def _traj(tr) -> dict:
    return {"sha256": digest(*tr), "outcome": int(tr.outcome), "num_steps": int(tr.num_steps)}


def roa_config_sweep() -> dict:
    """studies/configs/roa_table1.toml at 4 samples to 1 s, 2 a chunk in 2 lanes (verified)."""
    from lbcs_jax.sweep_config import build_inputs, load_config, run_inputs

    text = (ROOT / "studies" / "configs" / "roa_table1.toml").read_text()
    for old, new in (("t1 = 60.0", "t1 = 1.0"), ("n = 32", "n = 4"), ("chunk_size = 16", "chunk_size = 2")):
        assert old in text, old
        text = text.replace(old, new)
    text = text.replace("lanes = 16", "lanes = 2")
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "c.toml").write_text(text)
        cfg = load_config(Path(d) / "c.toml")
        inputs = build_inputs(cfg)
        res, _ = run_inputs(cfg, inputs[3], inputs[4], Path(d) / "out", progress=False, workers=1)
    return _rows(res)


def simulate_scenario_1() -> dict:
    """``lbcs simulate --scenario 1``: lb.simulate's defaults over the paper's 300 s."""
    import lbcs_jax as lb

    sc = lb.scenario(1)
    return _traj(lb.simulate(sc.x0, sc.params, sc.t1))


def reproduce_short() -> dict:
    """``lbcs reproduce``'s run of scenario 2 to 5 s, verified, 51 saved times."""
    from lbcs_jax.reproduce import REPRODUCE_SETTINGS, run_scenario

    run = run_scenario(2, t1=5.0, settings=REPRODUCE_SETTINGS._replace(n_save=51), verify=True)
    out = _traj(run.traj)
    out["derived_sha256"] = digest(run.ts, run.xs, run.dist, run.vel_margin, run.acc, run.U, run.U_ok)
    return out


def tune_two_steps() -> dict:
    """tune() of δ from Table 1 with δ1 = δ2 = 1000: two Adam steps on 2 starts, 1 held out, to 3 s."""
    import lbcs_jax as lb
    from lbcs_jax.sweep import place

    p = lb.scenario(1, delta=(1000.0, 1000.0, 1000.0, 2.0, 1.0, 5.0)).params
    offs = np.array([[0.5, -0.3, -0.6], [-0.4, 0.2, 0.5], [0.3, 0.3, -0.4]])
    x0s = place(np.zeros(12), ["x", "y", "z"], offs, p)
    r = lb.tune(p, x0s[:2], x0s[2:], 3.0, steps=2, progress=False)
    rows = [[*h["theta"], h["train"]["loss"], h["val"]["loss"], *h["grad"]] for h in r.history]
    gains = jax.tree_util.tree_leaves(r.final_params)
    return {"sha256": digest(np.asarray(rows, dtype=float), *gains), "steps": len(r.history), "stopped": r.stopped}


def benchmark_workloads() -> dict:
    """benchmarks/throughput.py's benign workload at n = 4 through each engine's chunk runner."""
    import lbcs_jax as lb

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import throughput

    out = {}
    cases = {
        "benign_dopri8_groups": ("benign", dict(solver="dopri8"), None),
        "benign_dopri8_lanes": ("benign", dict(solver="dopri8"), 2),
        "benign_sundman_groups": ("benign", dict(), None),
        "benign_sundman_lanes": ("benign", dict(), 2),
        "benign_sundman_mirror": ("benign", dict(lateral="mirror"), None),
    }
    for name, (work, kw, lanes) in cases.items():
        params, x0s, t1 = throughput.workload(work, 4)
        s = lb.Settings(n_save=11, **kw)
        res = lb.sweep(x0s, params, 2.0, settings=s, chunk_size=4, lanes=lanes, progress=False, workers=1)
        out[name] = _rows(res)
    return out


WORKLOADS = {
    "roa_config_sweep": roa_config_sweep,
    "simulate_scenario_1": simulate_scenario_1,
    "reproduce_short": reproduce_short,
    "tune_two_steps": tune_two_steps,
    "benchmark_workloads": benchmark_workloads,
}


def compute(names=None) -> dict:
    return {k: f() for k, f in WORKLOADS.items() if names is None or k in names}


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/output_fingerprints.py --write")
    DATA.parent.mkdir(exist_ok=True)
    DATA.write_text(json.dumps({"machine": machine(), "outputs": compute()}, indent=1) + "\n")
    print(f"wrote {DATA}")
