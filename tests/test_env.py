"""The dm_env environment (quadrig_mj.env) on the shared task (quadrig_mj.rl)."""

from __future__ import annotations

import dm_env
import mujoco
import numpy as np
import pytest

from quadrig_mj.env import make_env
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import load_rig
from quadrig_mj.plant.rotor import RotorDrive
from quadrig_mj.rl import RATE_BOUND_RAD_S


def _episode(seed: int, policy_seed: int, scenario: str = "realistic", reseed: bool = False):
    env = make_env(scenario, seed=0 if reseed else seed, time_limit_s=1.0)
    spec = env.action_spec()
    rng = np.random.default_rng(policy_seed)
    ts = env.reset(seed=seed) if reseed else env.reset()
    steps = [ts]
    while not ts.last():
        ts = env.step(rng.uniform(spec.minimum, spec.maximum, spec.shape))
        steps.append(ts)
    return env, steps


def test_default_scenario_is_nominal():
    env = make_env()
    assert env.task.scenario.name == "nominal"
    assert env.task.scenario.hardware == make_env("nominal").task.scenario.hardware
    assert env.task.scenario.hardware != make_env("realistic").task.scenario.hardware


def test_specs_and_random_episode():
    env, steps = _episode(seed=1, policy_seed=2)
    rig = load_rig()
    a = env.action_spec()
    assert a.shape == (4,) and np.all(a.minimum == -1.0) and np.all(a.maximum == 1.0)
    obs_spec = env.observation_spec()
    assert {k: v.shape for k, v in obs_spec.items()} == {
        "angles": (3,), "rates": (3,), "rotor_speeds": (4,)}
    lims = np.array([rig.joint_range(n) for n in ("phi", "theta", "psi")])
    assert np.array_equal(obs_spec["angles"].minimum, lims[:, 0])
    assert np.array_equal(obs_spec["angles"].maximum, lims[:, 1])
    assert np.all(obs_spec["rates"].maximum == RATE_BOUND_RAD_S)
    assert np.all(obs_spec["rotor_speeds"].minimum == rig.params.omega_min)
    assert np.all(obs_spec["rotor_speeds"].maximum == rig.params.omega_max)
    assert env.control_timestep() == pytest.approx(0.01)
    first, last = steps[0], steps[-1]
    assert first.first() and last.last()
    for ts in steps:
        for k, v in ts.observation.items():
            obs_spec[k].validate(v)  # bounded: raises when out of bounds
    rewards = np.array([ts.reward for ts in steps[1:]])
    assert np.all(np.isfinite(rewards)) and np.all(rewards <= 0)
    # a random policy slams the rig into a stop well before the 1 s limit: discount 0
    assert last.discount == 0.0 and len(steps) - 1 < 100
    # realistic: observations are encoder readings, whole counts of 2 pi / 2048, except
    # that a reading past a stop is clipped to the joint's range
    q = 2 * np.pi / 2048
    ang = np.array([ts.observation["angles"] for ts in steps])
    at_stop = np.isclose(np.abs(ang), lims[:, 1], rtol=0, atol=1e-12)
    assert at_stop[-1].any() and not at_stop[:-1].any()
    counts = ang[~at_stop] / q
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    # reward is minus the true attitude error, within the encoder's 1-count truncation
    # (before the last step, whose reading is clipped at the stop)
    ts = steps[-2]
    err = np.linalg.norm(ts.observation["angles"])
    assert abs(-ts.reward - err) < np.sqrt(3) * q


def test_action_mapping_about_hover():
    env = make_env()
    t, p = env.task, env.rig.params
    w = t.omega([-1.0, 0.0, 0.5, 1.0])
    h = p.omega_hover
    assert np.allclose(w, [p.omega_min, h, h + 0.5 * (p.omega_max - h), p.omega_max])
    assert np.array_equal(t.omega([2.0, -3.0, 0, 0])[:2], [p.omega_max, p.omega_min])
    a = np.array([-0.7, -0.1, 0.3, 0.9])
    assert np.allclose(t.action(t.omega(a)), a)
    # all zeros hold the rig at hover: with ideal sensors, rotor speeds stay at hover
    ts = env.reset()
    for _ in range(5):
        ts = env.step(np.zeros(4))
    assert np.allclose(ts.observation["rotor_speeds"], h, rtol=1e-6)


def test_same_seed_same_episode():
    _, a = _episode(seed=5, policy_seed=6)
    _, b = _episode(seed=5, policy_seed=6)
    _, c = _episode(seed=9, policy_seed=6)
    _, d = _episode(seed=5, policy_seed=6, reseed=True)  # reset(seed=5) on an env seeded 0
    flat = lambda steps: np.concatenate([np.concatenate(list(ts.observation.values()))
                                         for ts in steps])
    assert np.array_equal(flat(a), flat(b)) and not np.array_equal(flat(a[:1]), flat(c[:1]))
    assert np.array_equal(flat(a), flat(d))


def test_physics_matches_the_rotor_model_every_substep():
    """With ideal sensors, a 10 ms step is 10 physics steps of RotorDrive (aero refreshed
    before each): the true state must match a RotorDrive rollout bit for bit."""
    env = make_env("nominal", seed=0, time_limit_s=0.2)  # ideal sensors, no motor lag
    ts = env.reset()
    rig = load_rig()
    d = rig.make_data("hover")
    loop = env.loop
    d.qpos[:], d.qvel[:] = loop.qpos[0], loop.qvel[0]
    mujoco.mj_forward(rig.model, d)
    drive = RotorDrive(rig, d)
    a = np.array([0.1, -0.07, -0.05, 0.05])
    w = env.task.omega(a)
    for _ in range(10):
        ts = env.step(a)
        drive.command(w)
        drive.step(10)
        assert np.array_equal(loop.qpos[0], d.qpos) and np.array_equal(loop.qvel[0], d.qvel)
    assert np.array_equal(ts.observation["angles"], rig.state(d)[:3])
    assert dm_env.StepType.MID == ts.step_type


def test_bad_env_options():
    with pytest.raises(QuadrigError, match="control_timestep_s = 0.0015"):
        make_env(control_timestep_s=0.0015)
    with pytest.raises(QuadrigError, match="max_initial_angle_rad = 1.0"):
        make_env(max_initial_angle_rad=1.0)
    env = make_env("nominal")
    env.reset()
    for bad in ([np.nan, 0.0, 0.0, 0.0], [np.inf] * 4, [0.0, 0.0, 0.0], [[0.0] * 4], "hover",
                None):
        with pytest.raises(QuadrigError, match="must be 4 finite numbers in"):
            env.step(bad)


def test_baseline_controller_reproduces_its_run():
    """With baseline="lqr", gains="paper": stepping the environment with the baseline's
    action is `quadrig run --gains paper` from the same start (ideal sensors: the
    observations are the true angles). The only difference is the action mapping's round
    trip (Omega -> a -> Omega), a few ulp of 400 rad/s, so 1e-9 rad is a wide bound."""
    from quadrig_mj import api
    from quadrig_mj.studies.tuning import gain_set

    env = make_env("nominal", baseline="lqr", gains="paper", control_timestep_s=0.001,
                   time_limit_s=0.3, max_initial_angle_rad=0.3)
    assert env.task.baseline.config == {**env.task.baseline.config,
                                        **gain_set("paper").params("lqr")}
    assert env.task.baseline_gains == "paper (controllers/gains/paper.toml)"
    ts = env.reset(seed=1)
    x0 = env.task.loop.scenarios[0].initial_angles_rad
    angles = []
    while not ts.last():
        ts = env.step(env.task.baseline_action)
        angles.append(ts.observation["angles"])
    out = api.run(api.load_scenario("nominal", initial_angles_rad=x0, duration_s=0.3), "lqr",
                  gains="paper")
    assert np.abs(np.array(angles) - out.angles[1:]).max() < 1e-9
    assert np.abs(out.angles[-1] - out.angles[0]).max() > 0.1  # it did move
    assert env.task.baseline_action is None  # the episode has ended
    # the same episode again: the baseline is reset with the episode
    env.reset(seed=1)
    first = env.task.baseline_action.copy()
    env.step(first)
    env.reset(seed=1)
    assert np.array_equal(env.task.baseline_action, first)


def test_gains_default_robust_and_bad_gains():
    from quadrig_mj.studies.tuning import gain_set

    env = make_env(baseline="lqr")
    assert env.task.baseline_gains == gain_set("robust").source("lqr")
    assert make_env().task.baseline is None and make_env().task.baseline_action is None
    with pytest.raises(QuadrigError, match="gains 'best' is none of"):
        make_env(gains="best")
    with pytest.raises(QuadrigError, match="controller name|unknown|known"):
        make_env(baseline="nope")
