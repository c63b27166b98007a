"""The dm_env environment (quadrig_mj.env)."""

from __future__ import annotations

import dm_env
import mujoco
import numpy as np
import pytest

from quadrig_mj.env import make_env
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import load_rig
from quadrig_mj.plant.rotor import RotorDrive


def _episode(seed: int, policy_seed: int):
    env = make_env(seed=seed, time_limit_s=1.0)
    spec = env.action_spec()
    rng = np.random.default_rng(policy_seed)
    ts = env.reset()
    steps = [ts]
    while not ts.last():
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
        steps.append(ts)
    return env, steps


def test_specs_and_random_episode():
    env, steps = _episode(seed=1, policy_seed=2)
    rig = load_rig()
    a = env.action_spec()
    assert a.shape == (4,)
    assert np.array_equal(a.minimum, rig.model.actuator_ctrlrange[rig.motor, 0])
    assert np.array_equal(a.maximum, rig.model.actuator_ctrlrange[rig.motor, 1])
    obs_spec = env.observation_spec()
    assert {k: v.shape for k, v in obs_spec.items()} == {
        "angles": (3,), "rates": (3,), "rotor_speeds": (4,)}
    assert env.control_timestep() == pytest.approx(0.01)
    first, last = steps[0], steps[-1]
    assert first.first() and last.last()
    for ts in steps:
        for k, v in ts.observation.items():
            obs_spec[k].validate(v)
    rewards = np.array([ts.reward for ts in steps[1:]])
    assert np.all(np.isfinite(rewards)) and np.all(rewards <= 0)
    # a random policy slams the rig into a stop well before the 1 s limit: discount 0
    assert last.discount == 0.0 and len(steps) - 1 < 100
    # observations are encoder readings: whole counts of 2 pi / 2048 (HEDS-5700, x4)
    q = 2 * np.pi / 2048
    counts = np.array([ts.observation["angles"] for ts in steps]) / q
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    # reward is minus the true attitude error, within the encoder's 1-count truncation
    err = np.linalg.norm(last.observation["angles"])
    assert abs(-last.reward - err) < np.sqrt(3) * q


def test_same_seed_same_episode():
    _, a = _episode(seed=5, policy_seed=6)
    _, b = _episode(seed=5, policy_seed=6)
    _, c = _episode(seed=9, policy_seed=6)
    flat = lambda steps: np.concatenate([np.concatenate(list(ts.observation.values()))
                                         for ts in steps])
    assert np.array_equal(flat(a), flat(b)) and not np.array_equal(flat(a[:1]), flat(c[:1]))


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
    w = np.array([240.0, 210.0, 215.0, 235.0])
    for _ in range(10):
        ts = env.step(w)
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
    for bad in ([np.nan, 1.0, 1.0, 1.0], [200.0, 200.0, 200.0], [[200.0] * 4]):
        with pytest.raises(QuadrigError, match="must be 4 finite rotor speeds"):
            env.step(bad)
