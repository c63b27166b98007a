"""The gymnasium vector environment (quadrig_mj.vec_env) against N single environments.

The vector environment steps its environments with the compiled kernels of the whole-run
loop, the single environment with the per-sample loop calling the same kernels, so with the
same seeds and actions every observation, reward, flag and info must be bit for bit the
same as gymnasium's own ``SyncVectorEnv`` of single environments (one process), over
several episodes (autoreset included), with the board, noise, faults and a reference.
"""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import quadrig_mj.gym_env  # noqa: F401 - registers quadrig/Rig-v0
from quadrig_mj.errors import QuadrigError
from quadrig_mj.gym_env import ENV_ID
from quadrig_mj.sim.scenarios import load_scenario
from quadrig_mj.vec_env import RigVectorEnv

#: The realistic board and sensors without the freeze guard (which the kernels do not step).
BOARD = dataclasses.replace(load_scenario("realistic").scenario.hardware, freeze_guard=False)
#: Measured rotor speeds with noise, ideal rates, a longer delay.
MEASURED = dataclasses.replace(BOARD, rotor_speed_feedback="measured",
                               rotor_speed_noise_std_rad_s=0.5, rates="ideal",
                               command_delay_samples=3)

FAULTS = """\
extends = "realistic"
name = "vec_faults"

[[faults]]
kind = "rotor"
rotor = 2
time_s = 0.05
thrust_loss = 0.5

[[faults]]
kind = "dropout"
joint = "phi"
time_s = 0.03
duration_s = 0.05

[[faults]]
kind = "torque"
time_s = 0.0
duration_s = 0.06
torque_Nm = [0.05, 0.0, -0.02]
"""


def _pair(n, mode=AutoresetMode.NEXT_STEP, **kw):
    v = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                           autoreset_mode=mode, **kw)
    s = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync",
                           vector_kwargs={"autoreset_mode": mode}, **kw)
    return v, s


def _same_info(a, b):
    assert set(a) == set(b)
    for k in a:
        if isinstance(a[k], dict):
            _same_info(a[k], b[k])
        elif a[k].dtype == object:
            for x, y in zip(a[k], b[k]):
                assert (x is None and y is None) or np.array_equal(x, y)
        else:
            assert np.array_equal(a[k], b[k]), k


def _run_both(v, s, steps, seed, scale=0.5):
    """Step both with the same random actions; returns how many episodes ended how."""
    o1, i1 = v.reset(seed=seed)
    o2, i2 = s.reset(seed=seed)
    assert np.array_equal(o1, o2)
    _same_info(i1, i2)
    rng = np.random.default_rng(seed)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(steps):
        a = rng.uniform(-scale, scale, (v.num_envs, 4))
        r1, r2 = v.step(a), s.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert np.array_equal(x, y)
        _same_info(r1[4], r2[4])
        ends["terminated"] += int(r1[2].sum())
        ends["truncated"] += int(r1[3].sum())
    return ends


@pytest.mark.parametrize("case", ["nominal", "reference", "board-faults", "measured-faults",
                                  "freeze-guard"])
def test_same_numbers_as_single_environments(case, tmp_path):
    kw = {"time_limit_s": 0.15, "max_initial_angle_rad": 0.6}
    if case == "reference":
        kw.update(scenario="yaw_step")
    elif case in ("board-faults", "measured-faults"):
        path = tmp_path / "vec_faults.toml"
        path.write_text(FAULTS)
        kw.update(scenario=str(path), hardware=BOARD if case == "board-faults" else MEASURED)
    elif case == "freeze-guard":  # not compiled: the per-sample loop, the same numbers
        kw.update(scenario="realistic")
    v, s = _pair(5, **kw)
    assert v.unwrapped.compiled == (case != "freeze-guard")
    ends = _run_both(v, s, 60, seed=7, scale=1.0)
    # episodes end both ways: a stop (terminated) and the time limit (truncated)
    assert ends["terminated"] > 0 and ends["truncated"] > 0, ends


def test_same_step_autoreset_and_threads():
    """SAME_STEP: the last observation and verdict move to info["final_obs"] /
    ["final_info"]; threads give the same numbers as one thread."""
    kw = {"time_limit_s": 0.05, "max_initial_angle_rad": 0.6}
    v, s = _pair(4, AutoresetMode.SAME_STEP, **kw)
    assert v.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    ends = _run_both(v, s, 12, seed=1, scale=1.0)
    assert ends["truncated"] >= 8
    one = RigVectorEnv(6, time_limit_s=0.05)
    two = RigVectorEnv(6, time_limit_s=0.05, nthread=2)
    a, b = one.reset(seed=3)[0], two.reset(seed=3)[0]
    assert np.array_equal(a, b)
    rng = np.random.default_rng(0)
    for _ in range(12):
        act = rng.uniform(-1, 1, (6, 4))
        for x, y in zip(one.step(act)[:4], two.step(act)[:4]):
            assert np.array_equal(x, y)
    two.close()


def test_next_step_autoreset():
    """The step after an episode's last one starts the next episode: its first observation,
    reward 0, no flags, the action ignored; the last step's info holds the verdict."""
    v = RigVectorEnv(2, time_limit_s=0.03, max_initial_angle_rad=0.0)
    assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = gymnasium.make(ENV_ID, time_limit_s=0.03, max_initial_angle_rad=0.0)
    obs, _ = v.reset(seed=[4, 5])
    first, _ = single.reset(seed=5)
    assert np.array_equal(obs[1], first)
    for _ in range(2):
        _, r, term, trunc, info = v.step(np.zeros((2, 4)))
        assert not (term.any() or trunc.any()) and info == {}
    obs, r, term, trunc, info = v.step(np.zeros((2, 4)))
    assert trunc.all() and not term.any()
    assert list(info["status"]) == ["ok", "ok"] and info["_status"].all()
    obs, r, term, trunc, info = v.step(np.ones((2, 4)))  # ignored: a reset
    assert np.array_equal(r, [0.0, 0.0]) and not (term.any() or trunc.any()) and info == {}
    assert np.array_equal(obs[1], first)  # level start: the same first observation again
    assert not np.array_equal(v.step(np.ones((2, 4)))[0], obs)  # now the action acts


def test_made_by_gymnasium_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        v = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    u = v.unwrapped
    assert isinstance(u, RigVectorEnv) and u.num_envs == 3
    assert u.single_action_space == gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float64)
    assert u.action_space.shape == (3, 4) and u.observation_space.shape == (3, 10)
    obs, _ = v.reset(seed=0)
    assert v.observation_space.contains(obs)
    assert v.observation_space.contains(v.step(v.action_space.sample())[0])


@pytest.mark.parametrize("kwargs, match", [
    ({"num_envs": 0}, "num_envs = 0 must be an integer >= 1"),
    ({"num_envs": 2.5}, "num_envs = 2.5"),
    ({"num_envs": True}, "num_envs = True"),
    ({"num_envs": 2, "nthread": 0}, "nthread = 0"),
    ({"num_envs": 2, "autoreset_mode": "Disabled"}, "autoreset_mode = 'Disabled'"),
    ({"num_envs": 2, "baseline": "lqr"}, "baseline = 'lqr'"),
    ({"num_envs": 2, "control_timestep_s": 0.0015}, "control_timestep_s"),
])
def test_bad_settings_refused(kwargs, match):
    with pytest.raises(QuadrigError, match=match) as e:
        RigVectorEnv(**kwargs)
    assert "\n" not in str(e.value)


def test_bad_actions_refused():
    v = RigVectorEnv(3)
    with pytest.raises(QuadrigError, match="call reset"):
        v.step(np.zeros((3, 4)))
    v.reset(seed=0)
    bad = np.zeros((3, 4))
    bad[1, 2] = np.nan
    for actions, match in ((np.zeros((2, 4)), r"of shape \(2, 4\) must be 3 x 4 finite"),
                           (np.zeros(4), r"of shape \(4,\) must be 3 x 4"),
                           ("a", "str must be 3 x 4"), (None, "must be 3 x 4"),
                           (bad, r"actions\[1\] = \[0.0, 0.0, nan, 0.0\] must be 4 finite")):
        with pytest.raises(QuadrigError, match=match) as e:
            v.step(actions)
        assert "\n" not in str(e.value)
    with pytest.raises(QuadrigError, match="seed"):
        v.reset(seed=[1, 2])
