"""simulate(): labels that tell the truth, checked against independent evidence."""

import json

import jax
import numpy as np
import pytest

import lbcs_jax as lb
from lbcs_jax.cli import main
from lbcs_jax.simulate import STIFF_STEP_CONTROL

TSIT = dict(solver="tsit5")  # explicit: fast to compile; the default solver is tested once below


def easy_start(params):
    x0 = np.zeros(12)
    x0[:3] = np.asarray(params.target.tau) - np.array([0.0, 0.0, 0.5])  # 0.5 m below, at rest
    return x0


def test_easy_start_converges_with_nonincreasing_L(sc1):
    tr = lb.simulate(easy_start(sc1.params), sc1.params, 60.0, settings=lb.Settings())  # Settings' defaults
    assert tr.label == "converged"
    L = np.asarray(tr.L)[np.asarray(tr.valid)]
    assert np.all(np.isfinite(L)) and len(L) == lb.Settings().n_save
    # Independent of the label logic: consecutive differences, relative to L itself.
    assert np.max(np.diff(L) / L[:-1]) <= 1e-9
    assert L[-1] < 1e-3 * L[0]
    xe = np.asarray(tr.x_end)
    assert np.linalg.norm(xe[:3] - np.asarray(sc1.params.target.tau)) < 1e-3
    assert int(tr.solver_result) == 0 and float(tr.t_end) == 60.0


def test_explicit_and_implicit_solvers_agree_on_the_easy_start(sc1):
    x0 = easy_start(sc1.params)
    a = lb.simulate(x0, sc1.params, 20.0, **TSIT, rtol=1e-11, atol=1e-12, settings=lb.Settings())
    b = lb.simulate(x0, sc1.params, 20.0, rtol=1e-11, atol=1e-12, settings=lb.Settings())
    np.testing.assert_allclose(np.asarray(a.xs), np.asarray(b.xs), atol=1e-7)


def test_loose_tolerance_is_labelled_untrustworthy_not_converged(sc1):
    # Natural coordinates: rtol 1e-3 steps the vertical velocity across its bound (|u| > umax)
    # in the first milliseconds.
    tr = lb.simulate(
        sc1.x0, sc1.params, 300.0, **TSIT, rtol=1e-3, atol=1e-6, formulation="natural", settings=lb.Settings()
    )
    assert tr.label == "left_domain"
    assert float(tr.event_time) < 5.0
    assert float(tr.min_margin) < 0 or not bool(lb.paper.in_domain(tr.x_end, sc1.params))
    # Barrier coordinates cannot leave D(L), but at rtol 1e-3 a second integration parts from the
    # run within seconds, and the run is never called settled: it stalls at the arrival (the step
    # cap) or L rises there first — which of the two is decided by rounding (L rose by 7e2 in the
    # last 0.5 s before the stall with XLA's sin, cos and tanh, not with elementary.py's).
    partner = lb.Settings(solver="dopri5", rtol=1e-8, atol=1e-10, max_steps=20_000)  # cheap, independent
    tr = lb.simulate(sc1.x0, sc1.params, 300.0, **TSIT, rtol=1e-3, atol=1e-6, verify=partner, settings=lb.Settings())
    assert tr.label in ("lyapunov_increase", "max_steps")
    assert tr.label == "max_steps" or float(tr.max_L_rise) > 1.0
    assert float(tr.parted_at) < 10.0


def test_step_cap_is_labelled_max_steps(sc1):
    tr = lb.simulate(sc1.x0, sc1.params, 300.0, **TSIT, max_steps=50, settings=lb.Settings())
    assert tr.label == "max_steps"
    assert float(tr.t_end) < 300.0 and float(tr.event_time) == float(tr.t_end)
    v = np.asarray(tr.valid)
    assert v[0] and not v[-1]
    assert np.isnan(np.asarray(tr.xs)[~v]).all() and np.isfinite(np.asarray(tr.xs)[v]).all()


def test_short_horizon_is_not_converged(sc1):
    tr = lb.simulate(sc1.x0, sc1.params, 5.0, **TSIT, settings=lb.Settings())
    assert tr.label == "not_converged"
    L = np.asarray(tr.L)
    assert np.all(np.diff(L) <= 0)


def test_lyapunov_increase_is_detected():
    # A negative δ1 (refused by validation, so run the unvalidated pure core) turns the
    # x-channel damping into anti-damping: L really grows, and the label must say so.
    sc = lb.scenario(1)
    p = sc.params._replace(gains=sc.params.gains._replace(delta=sc.params.gains.delta.at[0].set(-0.1)))
    with pytest.raises(ValueError, match="δ1"):
        lb.params.validate_params(p)
    x0 = easy_start(p)
    x0[6] = 0.2
    tr = jax.jit(lb.simulate_batchable, static_argnames="settings")(
        x0, p, 0.0, 20.0, lb.Settings(solver="tsit5", n_save=201)
    )
    assert tr.label == "lyapunov_increase"
    L = np.asarray(tr.L)
    assert np.max(L - np.minimum.accumulate(L)) == pytest.approx(float(tr.max_L_rise))
    assert 0 < float(tr.event_time) < 20.0


def test_simulate_is_vmappable_with_per_sample_params(sc1, sc2):
    x0 = np.stack([easy_start(sc1.params), easy_start(sc2.params)])
    both = jax.tree_util.tree_map(lambda a, b: np.stack([a, b]), sc1.params, sc2.params)
    s = lb.Settings(solver="tsit5", n_save=51)
    batched = jax.jit(jax.vmap(lb.simulate_batchable, (0, 0, None, None, None)), static_argnums=4)(
        x0, both, 0.0, 10.0, s
    )
    for i, sc in enumerate((sc1, sc2)):
        one = lb.simulate(x0[i], sc.params, 10.0, settings=s)
        assert int(batched.outcome[i]) == int(one.outcome)
        # Batched XLA kernels round differently, and scenario 2's run amplifies it: measured 4.2e-8 in
        # u (1 m/s) by 10 s with elementary.py's polynomials, 7e-13 with XLA's own sin, cos, tanh (both
        # with 5 more steps batched); within the solver's rtol 1e-8. The field batched vs unbatched at
        # 300 random states: 86 % of components bitwise equal, the rest 1 ulp (median) to 60 apart;
        # sincos itself bitwise equal. Swapped or shared parameters differ by far more.
        np.testing.assert_allclose(np.asarray(batched.xs[i]), np.asarray(one.xs), rtol=1e-7, atol=1e-7)
    singles = [lb.simulate(x0[i], sc.params, 10.0, settings=s).label for i, sc in enumerate((sc1, sc2))]
    assert list(batched.label) == singles


def test_bad_settings_are_refused(sc1):
    with pytest.raises(ValueError, match="unknown simulate setting"):
        lb.simulate(sc1.x0, sc1.params, 1.0, rtoll=1e-3, settings=lb.Settings())
    with pytest.raises(ValueError, match="solver must be one of"):
        lb.simulate(sc1.x0, sc1.params, 1.0, solver="euler", settings=lb.Settings())
    with pytest.raises(ValueError, match="t1 must be > t0"):
        lb.simulate(sc1.x0, sc1.params, 0.0, settings=lb.Settings())
    for bad, msg in (
        ({"pcoeff": -0.1}, "pcoeff"),
        ({"icoeff": 0.0}, "icoeff must be > 0"),
        ({"newton_rtol": 0.0}, "newton_rtol"),
        ({"newton_atol": "1e-7"}, "newton_atol"),
    ):
        with pytest.raises(ValueError, match=msg):
            lb.simulate(sc1.x0, sc1.params, 1.0, **bad, settings=lb.Settings())
    with pytest.raises(ValueError, match="solver must be one of"):
        lb.sweep(np.asarray(sc1.x0)[None], sc1.params, 1.0, settings=lb.Settings(solver="euler"), progress=False)


def test_settings_check_themselves_when_built():
    import pickle

    good = lb.Settings()
    for build in (
        lambda: lb.Settings(solver="euler"),
        lambda: good._replace(rtol=-1.0),
        lambda: good._replace(max_steps=1.5),
        lambda: lb.Settings._make(["natural", "sundman_dp5", *good[2:]]),
        lambda: good.__replace__(rtol=-1.0),  # copy.replace on Python >= 3.13
        lambda: lb.Settings(formulation=["barrier"]),  # unhashable: a ValueError, not a TypeError
        lambda: lb.Settings(solver=["tsit5"]),
        lambda: lb.Settings(adjoint=["forward"]),
    ):
        with pytest.raises(ValueError, match="must be one of|rtol|max_steps|error coordinates"):
            build()
    with pytest.raises(ValueError, match="unknown setting"):
        good._replace(rtoll=1e-3)
    s = good._replace(rtol=1e-9)
    assert type(s) is lb.Settings and s.rtol == 1e-9 and pickle.loads(pickle.dumps(s)) == s
    assert hash(lb.Settings()) == hash(good)  # static under jit
    with pytest.raises(ValueError, match="must be an lbcs_jax.Settings"):
        lb.simulate(np.zeros(12), lb.make_params(), 1.0, settings={"rtol": 1e-9})


def test_make_solver_passes_the_newton_tolerances():
    from lbcs_jax.simulate import make_controller, make_solver

    kv = make_solver(lb.Settings(solver="kvaerno5", atol=1e-11, newton_rtol=1e-4))
    assert (kv.root_finder.rtol, kv.root_finder.atol) == (1e-4, 1e-7)  # the unset one: the measured default
    default = make_solver(lb.Settings(solver="kvaerno5", rtol=1e-9, atol=1e-11)).root_finder
    assert (default.rtol, default.atol) == (1e-5, 1e-7)  # STIFF_STEP_CONTROL, not the step's tolerances
    assert (
        make_controller(lb.Settings(solver="kvaerno5")).pcoeff,
        make_controller(lb.Settings(solver="kvaerno5")).icoeff,
    ) == (0.3, 0.4)
    assert (
        make_controller(lb.Settings(solver="tsit5")).pcoeff,
        make_controller(lb.Settings(solver="tsit5")).icoeff,
    ) == (0.0, 1.0)
    assert not hasattr(make_solver(lb.Settings(solver="tsit5", newton_rtol=1e-5)), "root_finder")
    c = make_controller(lb.Settings(pcoeff=0.3, icoeff=0.4, rtol=1e-7))
    assert (c.pcoeff, c.icoeff, c.rtol) == (0.3, 0.4, 1e-7)


def test_pi_control_and_loose_newton_cut_kvaerno5_steps_at_equal_accuracy():
    # Table 1's δ3 = 1000 (a 1 ms mode), a vertical start: the stiff benchmark workload.
    sc = lb.scenario(1)
    x0 = np.zeros(12)
    x0[:3] = np.asarray(sc.params.target.tau) + np.array([0.0, 0.0, 0.7])
    base = dict(rtol=1e-8, atol=1e-10, n_save=11, max_steps=50_000)
    ref = lb.simulate(x0, sc.params, 10.0, solver="dopri8", rtol=1e-12, atol=1e-14, n_save=11, settings=lb.Settings())
    # diffrax's defaults: the integral controller, Newton at the step's own tolerances
    plain = lb.simulate(
        x0,
        sc.params,
        10.0,
        solver="kvaerno5",
        pcoeff=0.0,
        icoeff=1.0,
        newton_rtol=1e-8,
        newton_atol=1e-10,
        **base,
        settings=lb.Settings(),
    )
    tuned = lb.simulate(x0, sc.params, 10.0, solver="kvaerno5", **STIFF_STEP_CONTROL, **base, settings=lb.Settings())
    default = lb.simulate(
        x0, sc.params, 10.0, solver="kvaerno5", **base, settings=lb.Settings()
    )  # STIFF_STEP_CONTROL is Kvaerno5's default
    assert int(default.num_steps) == int(tuned.num_steps)
    assert ref.label == plain.label == tuned.label
    err = {k: float(np.max(np.abs(np.asarray(t.ys) - np.asarray(ref.ys)))) for k, t in (("p", plain), ("t", tuned))}
    assert err["t"] < 1e-7 and err["t"] < 10 * err["p"] + 1e-9  # the same accuracy class
    # measured: 1140 steps (537 rejected) against 140 (4 rejected)
    assert 4 * int(tuned.num_steps) < int(plain.num_steps)
    assert int(tuned.num_rejected) < 0.1 * int(tuned.num_steps) < int(plain.num_rejected)


def test_cli_simulate_writes_three_files(tmp_path, capsys):
    from lbcs_jax.reproduce import REPRODUCE_SETTINGS

    rc = main(["simulate", "--scenario", "1", "--t1", "3", "--out", str(tmp_path)])  # reproduce's numerics
    assert rc == 0
    d = np.load(tmp_path / "trajectory.npz")
    assert set(d.files) >= {"ts", "xs", "L", "outcome"}
    assert d["xs"].shape == (REPRODUCE_SETTINGS.n_save, 12)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcome"] == str(d["outcome"]) == "not_converged"
    assert summary["settings"]["solver"] == "sundman_dp5"
    assert summary["final_distance_m"] > 70
    assert (tmp_path / "trajectory.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "outcome: not_converged" in out and "integrated to t1 = 3 s" in out
    rc = main(["simulate", "--scenario", "1", "--t1", "3", "--solver", "tsit5", "--out", str(tmp_path)])
    assert rc == 0 and json.loads((tmp_path / "summary.json").read_text())["settings"]["solver"] == "tsit5"


def test_cli_help_and_errors(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "simulate" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["simulate", "--scenario", "3", "--out", "x"])


def test_verify_confirms_a_good_run_and_flags_a_disputed_one(sc1):
    x0 = easy_start(sc1.params)
    tr = lb.simulate(x0, sc1.params, 30.0, verify=True, settings=lb.Settings())
    assert tr.label == "converged"
    assert np.isnan(float(tr.parted_at)) and float(tr.verify_max_diff) < 1e-6
    # A partner far too loose to be right: the answer can no longer be confirmed.
    loose = lb.Settings(solver="tsit5", rtol=1e-3, atol=1e-6)
    tr = lb.simulate(sc1.x0, sc1.params, 20.0, **TSIT, verify=loose, settings=lb.Settings())
    assert tr.label == "unresolved"
    assert 0 < float(tr.parted_at) <= 20.0 and float(tr.verify_max_diff) > 1e-6


def test_cli_reproduce_no_verify(tmp_path):
    rc = main(
        ["reproduce", "--out", str(tmp_path), "--t1", "2", "--n-save", "21", "--angle-sets", "default", "--no-verify"]
    )
    assert rc == 0
    runs = json.loads((tmp_path / "claims.json").read_text())["runs"]
    assert runs["1"]["partner"] is None and runs["2"]["axis_trusted_until"] is None
    assert np.all(np.isnan(np.load(tmp_path / "scenario2.npz")["axis_trusted_until"]))


def test_cli_reproduce_short_run(tmp_path):
    rc = main(
        ["reproduce", "--out", str(tmp_path), "--t1", "4", "--max-steps", "20000", "--n-save", "41"]
        + ["--angle-sets", "all"]
    )
    assert rc == 0
    claims = json.loads((tmp_path / "claims.json").read_text())
    keys = [r["key"] for r in claims["claims"]["1"]]
    for key in ("lyapunov_nonincreasing", "reach_time", "hovering", "near_horizontal", "inputs_bounded"):
        assert key in keys
    verdicts = {r["key"]: r["verdict"] for r in claims["claims"]["1"]}
    assert verdicts["lyapunov_nonincreasing"] == "reproduced"
    assert verdicts["reach_time"] == "unresolved"  # a 4 s horizon cannot reach the target
    assert verdicts["inputs_bounded"] == "contradicted"  # U1x, U1y undefined at the level start
    assert set(claims["sensitivity"]) == {"default", "tight", "loose"}
    for n in (1, 2):  # every run checked by the default partner, its result in the metadata and the npz
        partner = claims["runs"][str(n)]["partner"]
        assert partner["solver"] == "sundman_dp5" and partner["rtol"] == pytest.approx(1e-9)
        assert len(claims["runs"][str(n)]["axis_trusted_until"]) == 3
        d = np.load(tmp_path / f"scenario{n}.npz")
        assert set(d.files) >= {"ts", "xs", "L", "outcome", "parted_at", "axis_trusted_until"}
        for kind in ("path", "states", "inputs"):
            assert (tmp_path / f"scenario{n}_{kind}.png").stat().st_size > 10_000
    md = (tmp_path / "claims.md").read_text()
    assert "| 1 | hovering |" in md and "**reproduced**" in md


def test_one_set_of_single_run_defaults_shared_by_the_api_and_the_cli(sc1, tmp_path):
    """Catches two sets of defaults: lb.simulate without settings integrates as `lbcs simulate` does
    (SIMULATE_SETTINGS, with the same fall-back to the full lateral motion for a diffrax solver), and
    scenario 1's vertical start gets through the paper's 300 s (Settings()' per-sample budget of a
    sweep stopped it with max_steps at 85 s)."""
    import json

    from lbcs_jax.simulate import SIMULATE_SETTINGS, run_settings

    def cli(name, *extra):
        assert main(["simulate", "--scenario", "1", "--t1", "0.5", "--out", str(tmp_path / name), *extra]) == 0
        return lb.Settings(**json.loads((tmp_path / name / "summary.json").read_text())["settings"])

    assert run_settings() == SIMULATE_SETTINGS == cli("default")
    assert run_settings(solver="tsit5") == cli("tsit5", "--solver", "tsit5")
    assert run_settings(solver="tsit5").lateral == "full" and run_settings(rtol=1e-9).lateral == "mirror"
    with pytest.raises(ValueError, match="needs a crossing solver"):
        run_settings(solver="tsit5", lateral="mirror")
    x0 = np.asarray(sc1.x0).copy()
    x0[[0, 1, 6, 7]] = 0.0  # on the vertical line through the target
    tr = lb.simulate(x0, sc1.params, 300.0)
    assert tr.label == "not_converged" and float(tr.t_end) == 300.0
    assert lb.simulate(x0, sc1.params, 300.0, settings=lb.Settings()).label == "max_steps"
