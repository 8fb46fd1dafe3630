"""The Gymnasium environments: Gymnasium's own checker, seeding, the mask, the picture."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sensorimotor.adapters.sim.gym import ENV_IDS, ArenaEnv, PusherEnv, register_envs
from sensorimotor.adapters.sim.pusher import PusherWorld


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_passes_without_warnings(env_id: str) -> None:
    env = gymnasium.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning fails the test
        check_env(env.unwrapped)  # with a spec: the render mode and double close too
    env.close()


def test_ids_are_registered_once_and_truncate() -> None:
    register_envs()  # again: harmless
    env = gymnasium.make("sensorimotor/Arena-v0", max_episode_steps=5)
    env.reset(seed=0)
    ends = [env.step(0)[2:4] for _ in range(5)]
    assert ends == [(False, False)] * 4 + [(False, True)]
    env.close()


def test_same_seed_same_run_as_the_plain_world() -> None:
    env = PusherEnv()
    world = PusherWorld()
    obs, info = env.reset(seed=7)
    s, winfo = world.reset(seed=7)
    assert int(obs) == s and info["object"] == winfo["object"]
    for _ in range(50):
        a = int(env.action_space.sample(info["action_mask"]))
        obs, reward, terminated, _, info = env.step(a)
        s, feedback, winfo = world.step(a)
        assert (int(obs), reward, terminated) == (s, float(feedback), False)
        assert info["robot_x"] == winfo["robot_x"]
    env.close()


def test_unseeded_reset_follows_the_first_seed() -> None:
    a, b = ArenaEnv(), ArenaEnv()
    a.reset(seed=3)
    b.reset(seed=3)
    runs = [[e.reset()[1]["heading"] for _ in range(3)] for e in (a, b)]
    assert runs[0] == runs[1] and len(set(runs[0])) == 3


def test_action_mask_marks_impossible_arm_actions() -> None:
    env = PusherEnv()
    _, info = env.reset(seed=0, options={"object": "box"})
    mask = info["action_mask"]
    assert mask.dtype == np.int8 and mask.tolist() == [1, 1, 1, 1, 0, 1, 0, 1]
    _, _, _, _, info = env.step(5)  # lower the left arm
    assert info["action_mask"].tolist() == [1, 1, 1, 1, 1, 0, 0, 1]
    for _ in range(20):
        assert info["action_mask"][int(env.action_space.sample(info["action_mask"]))] == 1


def test_rgb_array_draws_the_world() -> None:
    env = gymnasium.make("sensorimotor/Pusher-v0", render_mode="rgb_array")
    env.reset(seed=0, options={"object": "can"})
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.shape == (240, 320, 3)
    assert frame.dtype == np.uint8
    can = np.all(frame == (170, 40, 40), axis=-1).sum()  # the can's colour
    assert can > 100
    env.step(3)  # hard right: the view follows the robot, the picture changes
    assert not np.array_equal(frame, env.render())
    env.close()


def test_bad_render_mode_and_step_before_reset() -> None:
    with pytest.raises(ValueError, match="render_mode 'human'; allowed: rgb_array"):
        PusherEnv(render_mode="human")
    with pytest.raises(RuntimeError, match="before reset"):
        ArenaEnv().step(0)
    assert ArenaEnv().render() is None  # no render mode: nothing drawn


def test_without_gymnasium_the_message_names_the_extra() -> None:
    code = (
        "import sys; sys.modules['gymnasium'] = None\n"  # as if it were not installed
        "import sensorimotor.adapters.sim  # the worlds need no Gymnasium\n"
        "try:\n"
        "    import sensorimotor.adapters.sim.gym\n"
        "except ImportError as exc:\n"
        "    print(exc)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "need the 'gym' extra: pip install 'sensorimotor[gym]'" in done.stdout
