"""The simulated worlds as Gymnasium environments (the optional extra ``gym``).

``pip install 'sensorimotor[gym]'`` brings Gymnasium; importing this module registers
``sensorimotor/Pusher-v0`` and ``sensorimotor/Arena-v0`` (also :func:`register_envs`), so::

    import gymnasium
    import sensorimotor.adapters.sim.gym  # registers the ids

    env = gymnasium.make("sensorimotor/Pusher-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    action = env.action_space.sample(info["action_mask"])  # a possible action
    obs, reward, terminated, truncated, info = env.step(action)

(``gymnasium.make("sensorimotor.adapters.sim.gym:sensorimotor/Pusher-v0")`` imports it for you.)

Each environment wraps one ``reset/step`` world of :mod:`sensorimotor.adapters.sim` and changes
nothing in it: the action space is ``Discrete(n_actions)`` and the observation space
``Discrete(n_sensors)``, in the paper's order (:attr:`action_labels`, :attr:`sensor_labels`); the
reward is the simulated observer's feedback (+1 reward, -1 penalty, 0 none). The worlds never end by
themselves (``terminated`` is always False); the registered ids cut an episode after 1000 steps
(``truncated``; ``max_episode_steps=`` changes it).

``info`` is the world's info dict (``object``, ``raw`` and the world's own keys, see
:class:`~sensorimotor.adapters.sim.pusher.PusherWorld`) with ``action_mask`` as an ``int8`` array, 1
= the action is possible now: ``env.action_space.sample(info["action_mask"])`` draws a possible one.

Seeding: ``reset(seed=s)`` resets the world with the same seed ``s``, so the environment and
the plain world give the same run for the same seed and actions; ``reset()`` without a seed
draws the world's seed from the environment's ``np_random`` (Gymnasium's discipline: one seed
fixes every later episode).

``render_mode="rgb_array"``: :meth:`render` returns the picture of
:mod:`sensorimotor.adapters.sim.draw` as a ``(240, 320, 3)`` uint8 array.
"""

from __future__ import annotations

import copy
from typing import Any, SupportsFloat

import numpy as np
import numpy.typing as npt

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "the Gymnasium environments need the 'gym' extra: pip install 'sensorimotor[gym]'"
    ) from exc

from sensorimotor.adapters.sim.arena import ArenaWorld
from sensorimotor.adapters.sim.draw import Caption, draw_world, rgb_array
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.world import Info, World

__all__ = ["ENV_IDS", "ArenaEnv", "PusherEnv", "SimEnv", "register_envs"]

ENV_IDS: dict[str, str] = {
    "sensorimotor/Pusher-v0": "sensorimotor.adapters.sim.gym:PusherEnv",
    "sensorimotor/Arena-v0": "sensorimotor.adapters.sim.gym:ArenaEnv",
}
"""The registered ids and their entry points."""
MAX_EPISODE_STEPS = 1000
"""Steps per episode under the registered ids."""

Frame = npt.NDArray[np.uint8]


class SimEnv(gymnasium.Env[np.int64, np.int64]):
    """A :class:`~sensorimotor.adapters.world.World` as a :class:`gymnasium.Env` (module
    docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(self, world: World, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}; allowed: {', '.join(self.metadata['render_modes'])}"
            )
        self.world = world
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(world.n_actions)
        self.observation_space = spaces.Discrete(world.n_sensors)
        self.action_labels = world.action_labels
        self.sensor_labels = world.sensor_labels
        self._info: Info | None = None
        self._caption = Caption()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        world_seed = seed if seed is not None else int(self.np_random.integers(2**63 - 1))
        s, info = self.world.reset(seed=world_seed, options=options)
        self._info = info
        self._caption = Caption(step=0)
        return np.int64(s), self._gym_info(info)

    def step(
        self, action: np.int64 | int
    ) -> tuple[np.int64, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._info is None:
            raise RuntimeError(f"{type(self).__name__}.step called before reset")
        s, feedback, info = self.world.step(int(action))
        self._info = info
        step = (self._caption.step or 0) + 1
        label = self.world.action_labels[int(action)]
        self._caption = Caption(step=step, action=label, feedback=feedback)
        return np.int64(s), float(feedback), False, False, self._gym_info(info)

    def render(self) -> Frame | None:
        if self.render_mode != "rgb_array":
            return None
        if self._info is None:
            raise RuntimeError(f"{type(self).__name__}.render called before reset")
        return rgb_array(draw_world(self.world, self._info, self._caption))

    def close(self) -> None:
        self.world.close()

    @staticmethod
    def _gym_info(info: Info) -> dict[str, Any]:
        out = copy.deepcopy(info)
        out["action_mask"] = np.asarray(info["action_mask"], dtype=np.int8)
        return out


class PusherEnv(SimEnv):
    """The pusher robot of section III-B (:class:`~sensorimotor.adapters.sim.pusher.PusherWorld`);
    keyword arguments other than ``render_mode`` go to the world."""

    def __init__(self, render_mode: str | None = None, **world: Any) -> None:
        super().__init__(PusherWorld(**world), render_mode)


class ArenaEnv(SimEnv):
    """The agent in the arena of section III-A
    (:class:`~sensorimotor.adapters.sim.arena.ArenaWorld`); keyword arguments other than
    ``render_mode`` go to the world."""

    def __init__(self, render_mode: str | None = None, **world: Any) -> None:
        super().__init__(ArenaWorld(**world), render_mode)


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (again without harm)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS
            )


register_envs()
