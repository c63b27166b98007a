"""Robust tuning: seeded case sets, the zero-failure constraint, the gains-file entry."""

from __future__ import annotations

import dataclasses
import math

import pytest

from quadrig_mj.errors import QuadrigError
from quadrig_mj.studies import robust
from quadrig_mj.studies.robustness import START_HORIZON_S, SetSummary, summarize
from quadrig_mj.studies.tuning import read_tuned_raw, tuned_params

# A cheap problem: small starts, 3 s, two Monte-Carlo plants and the uncertain plant.
SMALL = robust.CaseSet(seed=5, plants=2, realistic=0, corners=0, faults=(), duration_s=3.0,
                       start_bounds=(0.2, 0.2, 0.2), stress=False)


def test_case_sets_are_seeded_and_span_the_start_box():
    cs = robust.CaseSet()
    a, b = robust.cases(cs), robust.cases(cs)
    assert [(c.tag, c.scenario, c.seed) for c in a] == [(c.tag, c.scenario, c.seed) for c in b]
    tags = [c.tag for c in a]
    assert len(a) == 4 + cs.plants + 2 + 1 + cs.realistic + len(cs.faults)
    assert {"uncertain", "torque_step", "rotor_loss", "stops"} <= set(tags)
    lim = robust.START_BOUNDS
    for c in a:
        assert all(abs(x) <= m + 1e-12 for x, m in zip(c.scenario.initial_angles_rad, lim))
        # the goals' horizons: a fault scenario's own (10 s), 30 s from a start
        if c.tag in cs.faults:
            assert c.scenario.duration_s == robust.load_scenario(c.tag).scenario.duration_s
            assert c.scenario.duration_s == 10.0
        else:
            assert c.scenario.duration_s == cs.duration_s == START_HORIZON_S == 30.0
    corners = [c.scenario.initial_angles_rad for c in a if c.tag.startswith("corner")]
    assert corners == robust.corners()[:4]
    assert len(set(robust.corners())) == 8 and (0.68, 0.68, 3.0) in robust.corners()
    # realistic runs: the rig's hardware, each with its own noise seed and its own plant
    real = [c for c in a if c.tag.startswith("realistic")]
    assert len({c.scenario.seed for c in real}) == len(real)
    assert all(c.plant is not None and c.scenario.motor_lag for c in real)
    # the stress plants: 2 sigma along the yaw-kick direction Jp sqrt(b) / (Iz d), both ways
    kick, slug = (next(c for c in a if c.tag == t) for t in ("stress-kick", "stress-sluggish"))
    p, q = kick.scenario.perturbation, slug.scenario.perturbation
    assert p.jp * p.b ** 0.5 / (p.inertia[2] * p.d) == pytest.approx(math.exp(0.7))
    assert q.jp * q.b ** 0.5 / (q.inertia[2] * q.d) == pytest.approx(math.exp(-0.7))
    # another seed: other plants, starts and noise
    other = robust.cases(dataclasses.replace(cs, seed=cs.seed + 1))
    assert [c.seed for c in other if c.plant] != [c.seed for c in a if c.plant]
    assert other[4].scenario.initial_angles_rad != a[4].scenario.initial_angles_rad


def _summary(failures: int, p90: float) -> SetSummary:
    return SetSummary(runs=10, failures=failures, itse_median=p90 / 2, itse_p90=p90,
                      itse_p95=p90, itse_max=p90, worst_final_error_rad=0.0, reasons=())


def test_score_ranks_fewer_failures_first():
    feasible_but_slow = robust.score(_summary(0, 500.0))
    one_failure_fast = robust.score(_summary(1, 1e-3))
    assert feasible_but_slow < one_failure_fast < robust.score(_summary(2, 1e-3))
    assert robust.score(_summary(0, 0.1)) < feasible_but_slow
    nothing = robust.score(_summary(10, math.nan))
    assert nothing > robust.score(_summary(10, 1e3))


@pytest.mark.slow
def test_tuner_keeps_the_zero_failure_constraint():
    """Runs whose configuration has q_angle above a cap are declared failed (as a stop
    would): the search visits such candidates, and never returns one."""
    start = {"q_angle": 1.0e4, "q_yaw": 1.0e4, "q_rate": 1.0e2, "q_yaw_rate": 1.0e2,
             "q_integral": 1.0e2}
    cap = 2.0e4
    base = robust.sweep_runner(workers=1)

    def runner(jobs):
        rows = base(jobs)
        out = []
        for j, r in zip(jobs, rows):
            if dict(j.config)["q_angle"] > cap:
                r = {**r, "status": "limit-hit"}
            out.append(r)
        return out

    settings = robust.RobustSettings(generations=3, popsize=4, sigma0=0.3, seed=3,
                                     design=SMALL, validation=dataclasses.replace(SMALL, seed=6))
    r = robust.tune_robust("lqr", start, settings, runner=runner)
    assert r.design.failures == 0 and r.params["q_angle"] <= cap
    assert r.params["integral"] is True  # the robust options are fixed
    assert r.validation.runs == len(robust.cases(settings.validation))
    # the constraint was active: some candidates crossed the cap and failed
    assert any(s >= robust.FAILURE_PENALTY for g in r.generations for s in g.scores)
    assert robust.score(r.design) <= robust.score(r.start_design)
    assert r.runs == r.candidates * len(robust.cases(SMALL)) + r.validation.runs
    # deterministic given the seeds
    again = robust.tune_robust("lqr", start, settings, runner=runner)
    assert again.params == r.params and again.design == r.design


def _bowl_runner(best: dict[str, float]):
    """A runner whose runs all pass with ITSE a smooth bowl in the log-gains, least at
    ``best`` (1.0 there): cheap and exact, for the search's own logic."""
    def run(jobs):
        rows = []
        for j in jobs:
            cfg = dict(j.config)
            d = sum(math.log10(cfg[k] / v) ** 2 for k, v in best.items())
            rows.append({"status": "ok", "itse": 1.0 + d, "max_final_error_rad": 0.0,
                         "case": dict(j.tags)["case"]})
        return rows
    return run


def test_a_tiny_tuning_stops_on_a_cma_criterion_not_the_cap():
    best = {"q_angle": 3.0e4, "q_yaw": 2.0e3, "q_rate": 0.05, "q_yaw_rate": 0.02,
            "q_integral": 5.0e3}
    start = {"q_angle": 1.0e4, "q_yaw": 1.0e4, "q_rate": 1.0, "q_yaw_rate": 1.0,
             "q_integral": 1.0e2}
    one = dataclasses.replace(SMALL, plants=1, uncertain=False)
    settings = robust.RobustSettings(popsize=6, seed=3, design=one, validation=one)
    assert settings.generations == robust.GENERATION_CAP
    r = robust.tune_robust("lqr", start, settings, runner=_bowl_runner(best))
    stop = dict(r.stopped_by)
    assert r.converged and robust.CAP_STOP not in stop
    assert set(stop) & {"tolfun", "tolx", "tolflatfitness"}, stop
    assert len(r.generations) < settings.generations
    assert r.evaluations == 6 * len(r.generations)
    # it converged where the bowl is least (to the rounding and tolfun)
    assert robust.score(r.design) - 1.0 < 10 * robust.TOLFUN
    e = robust.entry(r)
    assert e["stopped_by"] == stop and e["converged"] is True
    assert e["generations_run"] == len(r.generations) and e["evaluations"] == r.evaluations
    # the same search with a cap of 3 generations: stopped by the cap, and says so
    capped = robust.tune_robust("lqr", start, dataclasses.replace(settings, generations=3),
                                runner=_bowl_runner(best))
    assert dict(capped.stopped_by) == {robust.CAP_STOP: 3} and not capped.converged
    assert "NOT a CMA-ES stopping criterion" in capped.stop_text()


def test_entry_round_trips_through_the_gains_file(tmp_path):
    s = summarize([{"status": "ok", "itse": 0.5, "max_final_error_rad": 0.001},
                   {"status": "limit-hit", "itse": 0.1, "max_final_error_rad": 3.0}])
    res = robust.RobustResult(
        controller="lqr", params={"integral": True, "q_angle": 123.4}, design=s,
        validation=s, start_params={"integral": True, "q_angle": 1.0}, start_design=s,
        generations=(robust.Generation(0, 2e6, 1e6 + 0.5, 1, (2e6, 1e6 + 0.5)),),
        candidates=3, runs=6, wall_s=1.25, settings=robust.RobustSettings(),
        stopped_by=(("tolfun", 1e-3),), evaluations=2)
    path = tmp_path / "robust.toml"
    robust.write_robust({"lqr": res}, path)
    assert tuned_params("lqr", path) == {"integral": True, "q_angle": 123.4}
    stored = read_tuned_raw(path)["lqr"]
    assert stored["design"]["failures"] == 1 and stored["design"]["reasons"] == "limit-hit: 1"
    assert stored["stopped_by"] == {"tolfun": 1e-3} and stored["evaluations"] == 2
    assert robust.same_entry(stored, robust.entry(res))
    assert not robust.same_entry(stored, robust.entry(dataclasses.replace(res, runs=7)))
    assert robust.same_entry(stored, robust.entry(dataclasses.replace(res, wall_s=9.0)))


@pytest.mark.parametrize("bad, match", [
    (dict(plants=-1), "plants = -1"), (dict(corners=3), "corners = 3"),
    (dict(duration_s=0.0), "duration_s = 0.0"), (dict(sigma=2.0), "spread"),
    (dict(start_bounds=(0.1, 0.1)), "start_bounds")])
def test_case_set_rejects_bad_values(bad, match):
    with pytest.raises(QuadrigError, match=match):
        robust.CaseSet(**bad)


def _too_short(monkeypatch):
    """Robust settings whose runs (0.3 s from up to 0.2 rad) cannot settle: every design
    run fails as not regulated (the runs are real; only the horizon is short)."""
    short = dataclasses.replace(SMALL, duration_s=0.3)
    settings = robust.RobustSettings(generations=0, design=short,
                                     validation=dataclasses.replace(short, seed=6))
    monkeypatch.setattr(robust, "default_robust_settings", lambda name: settings)


def test_an_infeasible_robust_tuning_writes_nothing_and_says_why(monkeypatch, capsys, tmp_path):
    from quadrig_mj.cli.main import main

    _too_short(monkeypatch)
    out = tmp_path / "mine.toml"
    assert main(["tune", "lqr", "--objective", "robust", "--out", str(out), "--workers", "1",
                 "--quiet"]) == 1
    cap = capsys.readouterr()
    assert not out.exists()
    import re

    m = re.search(r"lqr: INFEASIBLE: no candidate passed every design run; the best "
                  r"\((\d) of 3 failed\) fails on:", cap.out)
    assert m and int(m.group(1)) >= 1
    lines = [ln.strip() for ln in cap.out.splitlines() if ln.startswith("  ")]
    assert len(lines) == int(m.group(1))
    assert all(re.fullmatch(r"(plant\d|uncertain): not-regulated \(final error \S+ rad\)", ln)
               for ln in lines)
    assert "nothing written" in cap.out
    assert cap.err.strip().count("\n") == 0 and "no feasible candidate for lqr" in cap.err


def test_allow_infeasible_writes_a_file_that_says_so(monkeypatch, capsys, tmp_path):
    from quadrig_mj.cli.main import main

    _too_short(monkeypatch)
    out = tmp_path / "mine.toml"
    assert main(["tune", "lqr", "--objective", "robust", "--out", str(out), "--workers", "1",
                 "--quiet", "--allow-infeasible"]) == 0
    text = out.read_text()
    head = "".join(ln + "\n" for ln in text.splitlines() if ln.startswith("#"))
    assert "INFEASIBLE" in head and "(lqr)" in head
    # a user's file never claims to be a shipped set
    assert "a user's tuning, not one of the shipped gain sets" in head
    assert "default of every command" not in text
    assert read_tuned_raw(out)["lqr"]["feasible"] is False


def test_only_the_shipped_file_claims_to_be_the_robust_set():
    head = robust.ROBUST_PATH.read_text().splitlines()[0]
    assert head.startswith("# The `robust` gain set: the default of every command")
    assert robust.is_shipped(robust.ROBUST_PATH) and not robust.is_shipped("robust.toml")
    assert "default of every command" not in robust.USER_ROBUST_HEADER


def test_realistic_starts_run_on_the_realistic_rig_as_the_goals_do():
    cs = robust.CaseSet(realistic_starts=((0.68, 0.0, -3.0),))
    (c,) = [c for c in robust.cases(cs) if c.tag.startswith("realistic-start")]
    goal = robust.load_scenario("realistic").scenario
    assert c.scenario.initial_angles_rad == (0.68, 0.0, -3.0)
    assert c.scenario.seed == goal.seed and c.scenario.motor_lag and c.plant is None
    assert c.scenario.duration_s == START_HORIZON_S
    with pytest.raises(QuadrigError, match="realistic start"):
        robust.CaseSet(realistic_starts=((0.1, 0.2),))
