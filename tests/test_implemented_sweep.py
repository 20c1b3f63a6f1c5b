"""Sampled-data sweeps (issue 36, item 3): lbcs_jax.implemented_sweep, the [implementation] config table
and studies/robustness.py. Each test names the wrong answer it catches; the planted-bug test shows that
the summary check fails on the bug it is about.

Runtime: two compilations of the vmapped chunk (one structure, two chunk sizes), runs of 0.3 s simulated."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax import implemented_sweep as isw
from lbcs_jax.implementation import Implementation
from lbcs_jax.questions import wilson_interval
from lbcs_jax.sampled import CONSTRAINT_NAMES, IMPLEMENTED_OUTCOMES, simulate_implemented

ROOT = Path(__file__).resolve().parents[1]
P = lb.scenario(1).params
S = lb.Settings(n_save=11)
T1 = 0.3
HOVER = np.r_[np.asarray(P.target.tau), np.zeros(9)]


def _imps():
    """Per-sample implementations of one structure: rates, delay, rotor limits, mass, wind, noise, seeds."""
    spec = [(500, 0, 3.0, 1.0, 1.0), (250, 1, 0.5, 1.1, 40.0), (400, 0, 2.0, 0.9, 0.0), (1000, 0, 50.0, 1.0, 0.0)]
    return [
        Implementation(
            control_rate_hz=r,
            delay_periods=d,
            thrust_to_weight=tw,
            m_factor=m,
            wind=(w, 0, 0),
            noise_std=(1e-4,) * 12,
            seed=i,
        )
        for i, (r, d, tw, m, w) in enumerate(spec)
    ]


def _starts():
    x = np.tile(HOVER, (4, 1))
    x[1, 3] = 0.01
    x[2, 0] += 0.5
    x[3, 2] += 0.6  # within r_tau = 1 m of tau: reaches at t = 0
    return x


@pytest.fixture(scope="module")
def batch():
    imps = _imps()
    rows = isw.sweep_implemented(
        _starts(), P, T1, implementation=isw.stack_implementations(imps), settings=S, chunk_size=3, progress=False
    )
    return imps, rows


def test_per_sample_implementations_in_a_sweep_equal_single_runs(batch):
    """Labels, constraints and counts bit for bit, floats to 1e-12 (measured: equal or 1 ulp apart).
    Catches: a leaf broadcast across the batch instead of taken per sample, the padding of the last chunk
    leaking into a row, one saved grid for the whole chunk (reach_time, min_margin on the wrong grid),
    rows reordered by the chunking."""
    imps, rows = batch
    labels = [IMPLEMENTED_OUTCOMES[o] for o in rows["outcome"]]
    assert len(set(labels)) > 1, labels  # the batch must not be trivially uniform
    for i, (x0, imp) in enumerate(zip(_starts(), imps, strict=True)):
        r = simulate_implemented(x0, P, T1, implementation=imp, settings=S)
        for k in isw.ROW_FIELDS:
            if k == "reach_time":
                d = np.linalg.norm(np.asarray(r.xs)[:, :3] - np.asarray(P.target.tau), axis=1)
                hit = np.asarray(r.valid) & (d <= float(P.target.radius))
                want = np.asarray(r.ts)[np.argmax(hit)] if hit.any() else np.nan
            else:
                want = np.asarray(getattr(r, k))
            a = rows[k][i]
            if np.issubdtype(a.dtype, np.floating):  # XLA's vmapped program may round 1 ulp apart
                np.testing.assert_allclose(a, want, rtol=1e-12, atol=1e-15, err_msg=f"sample {i} {k}")
            else:
                np.testing.assert_array_equal(a, want, err_msg=f"sample {i} {k}")
    assert rows["reach_time"][3] == 0.0


def test_shared_implementation_gets_per_sample_seeds_and_validates_in_one_line():
    """Catches: every sample sharing one noise realisation (seeds not derived per sample), seeds that
    depend on n (sample i's seed must be the same in a larger sweep), a bad batch or dtype accepted or
    reported in a multi-line traceback."""
    s4, s9 = isw.sample_seeds(7, 4), isw.sample_seeds(7, 9)
    assert len(set(s4.tolist())) == 4 and np.array_equal(s4, s9[:4]) and not np.array_equal(s4, isw.sample_seeds(8, 4))
    imp = Implementation(control_rate_hz=500)
    for bad, match in [
        (dict(x0s=np.zeros((3, 11))), "x0s must have shape"),
        (dict(x0s=np.tile(HOVER, (3, 1)).astype(np.float32)), "float64"),
        (dict(implementation=isw.stack_implementations([imp, imp])), "batch of shape"),
        (dict(implementation=Implementation()), "control_rate_hz is None"),
        (dict(chunk_size=0), "chunk_size"),
    ]:
        kw = dict(x0s=np.tile(HOVER, (3, 1)), implementation=imp) | bad
        with pytest.raises(ValueError, match=match) as err:
            isw.sweep_implemented(kw.pop("x0s"), P, T1, settings=S, progress=False, **kw)
        assert "\n" not in str(err.value)


def _summary_failures(summary_fn) -> list[str]:
    """What is wrong in ``summary_fn``'s answers on hand-made rows with known counts: 10 samples, 4
    violated (3 first on 'u', 1 on 'phi', two of them after passing through the ball), 1 nonfinite,
    3 reached safely (2 of them converged), 2 neither."""
    o = np.array([IMPLEMENTED_OUTCOMES.index(k) for k in ["converged"] * 3 + ["not_converged"] * 7])[::-1].copy()
    o[5:7] = IMPLEMENTED_OUTCOMES.index("converged")
    o[7:] = IMPLEMENTED_OUTCOMES.index("not_converged")
    o[:4] = IMPLEMENTED_OUTCOMES.index("violated")
    o[4] = IMPLEMENTED_OUTCOMES.index("nonfinite")
    u, phi = CONSTRAINT_NAMES.index("u"), CONSTRAINT_NAMES.index("phi")
    rows = {
        "outcome": o,
        "violation_constraint": np.array([u, u, u, phi, -1, -1, -1, -1, -1, -1]),
        "reach_time": np.array([0.1, 0.2, np.nan, np.nan, np.nan, 1.0, 2.0, 3.0, np.nan, np.nan]),
        "violation_time": np.array([0.5, 0.6, 0.7, 0.8] + [np.nan] * 6),
        "saturation_fraction": np.linspace(0, 0.9, 10),
    }
    s = summary_fn(rows)
    want = {
        ("violation", "overall"): (4, 9),
        ("violation", "by_constraint", "u"): (3, 9),
        ("violation", "by_constraint", "phi"): (1, 9),
        ("violation", "by_constraint", "v"): (0, 9),
        ("reach",): (3, 9),
        ("reach_given_no_violation",): (3, 5),
        ("settle",): (2, 9),
    }
    bad = []
    for path, (k, n) in want.items():
        a = s
        for p in path:
            a = a[p]
        if (a["k"], a["n"]) != (k, n):
            bad.append(f"{'.'.join(path)}: {a['k']}/{a['n']}, want {k}/{n}")
        if (a["ci_low"], a["ci_high"]) != wilson_interval(k, n):
            bad.append(f"{'.'.join(path)}: interval {(a['ci_low'], a['ci_high'])} is not wilson_interval({k}, {n})")
    if abs(s["saturation"]["mean"] - 0.45) > 1e-12 or s["saturation"]["max"] != 0.9:
        bad.append(f"saturation {s['saturation']}")
    if s["n_unresolved"] != 1 or abs(s["violation_time"]["median"] - 0.65) > 1e-12:
        bad.append(f"unresolved {s['n_unresolved']}, violation time {s['violation_time']}")
    return bad


def test_summary_counts_and_wilson_intervals(batch):
    """Catches: a violation counted under the wrong constraint, a nonfinite sample in a denominator, a
    violated sample that passed through the ball counted as reached, an interval that is not
    questions.wilson_interval of the counts; also on a real sweep's rows."""
    assert _summary_failures(isw.implemented_summary) == []
    s = isw.implemented_summary(batch[1])
    v = s["violation"]["overall"]
    assert (v["ci_low"], v["ci_high"]) == wilson_interval(v["k"], v["n"])
    assert sum(a["k"] for a in s["violation"]["by_constraint"].values()) == v["k"]


def test_planted_bug_violated_counted_as_reached_fails(monkeypatch):
    """The check above fails when the summary counts every sample with a reach time as reached (violated
    ones included)."""
    monkeypatch.setattr(isw, "reached", lambda rows: np.isfinite(np.asarray(rows["reach_time"], float)))
    assert any(f.startswith("reach") for f in _summary_failures(isw.implemented_summary))


CFG = """
scenario = 1
t1 = 0.3
n = 3
seed = 5
chunk_size = 3
[sampler]
coords = ["x", "y"]
low = [-0.5, -0.5]
high = [0.5, 0.5]
[implementation]
{imp}
[settings]
n_save = 11
"""
GOOD = """control_rate_hz = 500
thrust_to_weight = 3.0
m_factor = { uniform = [0.9, 1.1] }
"inertia_factor[1]" = { log_uniform = [0.8, 1.25] }
wind_speed = [2.0, 0.0, 0.0]
drag = 0.06125
noise_std = [0.0, 0.0, 0.0, 1e-4, 1e-4, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"""


def test_implementation_table_parses_and_runs_like_sweep_implemented(tmp_path):
    """Catches: a sampled range not drawn per sample (or outside its range), the wind speed not converted
    to drag·|v|·v, per-sample seeds not derived from the config seed, a config run that differs from
    sweep_implemented on the same inputs, files missing."""
    import tomllib

    from lbcs_jax.sweep_config import build_inputs, run_config, sample_implementation, validate_config

    cfg = validate_config(tomllib.loads(CFG.format(imp=GOOD)))
    imp, vals = sample_implementation(cfg["implementation"], 3, cfg["seed"])
    m = np.asarray(imp.m_factor)
    assert m.shape == (3,) and np.all((m >= 0.9) & (m <= 1.1)) and len(set(m.tolist())) == 3
    i1 = np.asarray(imp.inertia_factor)[:, 1]
    assert np.all((i1 >= 0.8) & (i1 <= 1.25)) and np.all(np.asarray(imp.inertia_factor)[:, 0] == 1.0)
    np.testing.assert_allclose(np.asarray(imp.wind)[0], [0.06125 * 4.0, 0, 0], rtol=1e-15)
    assert np.array_equal(np.asarray(imp.seed), isw.sample_seeds(5, 3))
    summary = run_config(cfg, tmp_path, progress=False)
    assert {"samples.npz", "summary.json"} <= {p.name for p in tmp_path.iterdir()}
    js = json.loads((tmp_path / "summary.json").read_text())
    assert js["kind"] == "implemented" and js["n"] == 3 and "violated" in summary["text"]
    _, _, _, x0s, pb = build_inputs(cfg)
    direct = isw.sweep_implemented(x0s, pb, 0.3, implementation=imp, settings=cfg["settings"], progress=False)
    with np.load(tmp_path / "samples.npz") as z:
        for k in isw.ROW_FIELDS:
            np.testing.assert_array_equal(z[k], direct[k], err_msg=k)


@pytest.mark.parametrize(
    "line, key",
    [
        ("control_rate_hz = 0", "implementation.control_rate_hz"),
        ("control_rate_hz = true", "implementation.control_rate_hz"),
        ("thrust_to_weight = -1", "implementation.thrust_to_weight"),
        ("m_factor = { uniform = [1.1, 0.9] }", "implementation.m_factor.uniform"),
        ("m_factor = { normal = [1.0, 0.1] }", "implementation.m_factor.normal"),
        ("m_factor = { uniform = [-1.0, 1.1] }", "implementation.m_factor"),
        ("delay_periods = 2", "implementation.delay_periods"),
        ("wind = [1.0, 0.0]", "implementation.wind"),
        ('"wind[3]" = 1.0', "implementation.wind[3]"),
        ("seed = 3", "implementation.seed"),
        ("rate = 500", "implementation.rate"),
        ("wind_speed = [2.0, 0.0, 0.0]", "implementation.drag"),
        ("inertia_factor = { uniform = [0.9, 1.1] }", "implementation.inertia_factor"),
        ("noise_std = [-1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]", "implementation.noise_std"),
    ],
)
def test_a_bad_implementation_value_is_refused_naming_the_key(line, key):
    """Catches: a bad [implementation] value accepted, refused without naming its key, or in more than
    one line."""
    import tomllib

    from lbcs_jax.sweep_config import validate_config

    imp = "control_rate_hz = 500\n" + line if not line.startswith("control_rate_hz") else line
    with pytest.raises(ValueError) as err:
        validate_config(tomllib.loads(CFG.format(imp=imp)))
    msg = str(err.value)
    assert f"'{key}'" in msg and "\n" not in msg, msg


def test_study_script_at_tiny_size_writes_its_files(tmp_path):
    """Catches: the study script broken (an import, a key of the summary, a figure) or writing nothing."""
    doc, data = tmp_path / "robustness.md", tmp_path / "robustness.json"
    subprocess.run(
        [sys.executable, str(ROOT / "studies" / "robustness.py"), "--quick", "--doc", str(doc), "--json", str(data)],
        check=True,
        cwd=ROOT,
        capture_output=True,
        timeout=300,
    )
    js = json.loads(data.read_text())
    assert js["curves"] and "violation" in doc.read_text()
    assert sorted(p.name for p in tmp_path.glob("*.png"))
