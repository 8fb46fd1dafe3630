"""Twins: a turntable world whose readings occur in the same proportions for every object (issue
16, item 3), and a variant whose reading sequences do too (issue 25: only contingencies work).

In the pusher a reading alone already names the object (the box's flat face reads "even" four
times as often as the can's), so footnote 1's premise does not hold there. Here a single reading
tells nothing by construction. An object sits on a turntable in front of a fixed sensor; its pose
is one of ``poses`` (10) steps around, and the sensor reads which of the 5 faces is in front (face =
pose // 2, the paper's 5 values), with probability ``noise`` a uniformly random value instead.
The robot has the paper's 4 locomotion actions, little/hard left/right, which push the object
round. The objects come in pairs that look alike and differ in how they respond:

* ``block`` and ``mirror block`` (how they move): a little push turns them 1 pose, a hard push
  2, but the mirror block sits on a crank and turns the other way;
* ``ball`` and ``heavy ball`` (how they resist): a little push turns them 1 pose, a hard one
  3, but the heavy ball stays put with probability ``resist`` (0.6).

Every response is a mixture of turns of the ring, so the transition matrix of every object is
doubly stochastic: under any policy that does not look at the pose (random actions, say) each
pose, hence each face, is in front equally often, for every object. The proportions of the
readings are the same for all four; their sequences are not for the balls: the heavy ball stays
put more often, so its reading repeats more often, and a model of the readings alone, without
the actions (p(s(t+1) | s(t))), tells the ball from the heavy ball. Only the blocks differ in
nothing but p(s(t+1) | s(t), a(t)), the SMCs.

``variant="contingent"`` makes that hold for all four: ``block`` and ``mirror block`` as above,
``gear`` and ``mirror gear`` turning 2 poses per little push and 1 per hard one (the mirror gear
the other way). Each object turns by -2, -1, +1 or +2 poses, each action a different one of them,
so under uniformly random actions every object's poses follow the same Markov chain (a turn of
-2, -1, +1, +2 with probability 1/4 each) and its readings the same hidden Markov chain: no model of
the readings alone can tell them apart, only how they answer each action can
(:meth:`TwinsWorld.pose_transition` gives p(pose' | pose, a) per object).

``info``: ``object`` (the object on the turntable), ``action_mask`` (all possible), ``raw``
([pose], the true pose as a float), ``placed`` (the object the experimenter put down in
this step or reset, else None). :meth:`place_object` swaps the object (its pose is kept).
No reward: feedback is always 0. Draws only from the generator made from ``reset``'s seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorimotor.adapters.world import Info, check_action

__all__ = ["CONTINGENT", "TWINS", "VARIANTS", "Response", "TwinsWorld"]


@dataclass(frozen=True)
class Response:
    """How an object turns when pushed: poses per little/hard push, direction, resistance."""

    little: int
    hard: int
    sign: int = 1
    resist: float = 0.0


TWINS: dict[str, Response] = {
    "block": Response(1, 2, +1, 0.0),
    "mirror block": Response(1, 2, -1, 0.0),
    "ball": Response(1, 3, +1, 0.0),
    "heavy ball": Response(1, 3, +1, 0.6),
}
"""The objects, in pairs that look alike (module docstring)."""

CONTINGENT: dict[str, Response] = {
    "block": Response(1, 2, +1, 0.0),
    "mirror block": Response(1, 2, -1, 0.0),
    "gear": Response(2, 1, +1, 0.0),
    "mirror gear": Response(2, 1, -1, 0.0),
}
"""The contingency-only variant's objects (module docstring): each turns by one of -2, -1, +1, +2
poses per action, every object a different assignment of those four turns to the four actions."""

VARIANTS: dict[str, dict[str, Response]] = {"twins": TWINS, "contingent": CONTINGENT}
"""The worlds by name: the twins (pairs that look alike) and the contingency-only variant."""

ACTIONS = ("little left", "hard left", "little right", "hard right")
FACES = ("face 1", "face 2", "face 3", "face 4", "face 5")


class TwinsWorld:
    """The turntable world of the module docstring."""

    name = "twins"
    n_actions = len(ACTIONS)
    n_sensors = len(FACES)
    action_labels = ACTIONS
    sensor_labels = FACES

    def __init__(
        self,
        objects: tuple[str, ...] | None = None,
        *,
        noise: float = 0.1,
        resist: float | None = None,
        poses: int = 10,
        variant: str = "twins",
    ) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant {variant!r}; allowed: {', '.join(VARIANTS)}")
        table = VARIANTS[variant]
        objects = tuple(table) if objects is None else tuple(objects)
        unknown = [o for o in objects if o not in table]
        if unknown or not objects:
            raise ValueError(f"objects {unknown or objects!r}; allowed: {', '.join(table)}")
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"noise {noise!r}; allowed: a probability in [0, 1]")
        if resist is not None and not 0.0 <= resist < 1.0:
            raise ValueError(f"resist {resist!r}; allowed: a probability in [0, 1)")
        if poses < self.n_sensors or poses % self.n_sensors:
            raise ValueError(f"poses {poses}; allowed: a multiple of {self.n_sensors}")
        self.objects, self.variant = objects, variant
        self.noise, self.poses = float(noise), int(poses)
        self.responses = {
            o: table[o] if resist is None or table[o].resist == 0 else Response(1, 3, 1, resist)
            for o in objects
        }
        self._rng = np.random.default_rng(0)
        self._object = self.objects[0]
        self._pose = 0
        self._placed: str | None = None
        self._closed = False

    def _read(self) -> int:
        if self.noise and float(self._rng.random()) < self.noise:
            return int(self._rng.integers(self.n_sensors))
        return self._pose * self.n_sensors // self.poses

    def _info(self) -> Info:
        placed, self._placed = self._placed, None
        return {
            "object": self._object,
            "action_mask": (True,) * self.n_actions,
            "raw": [float(self._pose)],
            "placed": placed,
        }

    def place_object(self, label: str | None = None) -> str:
        """Put ``label`` (default: one drawn at random) on the turntable; its label."""
        if label is None:
            label = self.objects[int(self._rng.integers(len(self.objects)))]
        if label not in self.objects:
            raise ValueError(f"object {label!r}; allowed: {', '.join(self.objects)}")
        self._object, self._placed = label, label
        return label

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, Info]:
        if self._closed:
            raise RuntimeError("the twins world is closed")
        self._rng = np.random.default_rng(seed)
        self._pose = int(self._rng.integers(self.poses))
        self.place_object((options or {}).get("object"))
        return self._read(), self._info()

    @staticmethod
    def _turn(r: Response, a: int) -> int:
        """The poses action ``a`` turns an object of response ``r`` (when it does not resist)."""
        turn = r.little if a in (0, 2) else r.hard
        direction = -1 if a in (0, 1) else 1
        return r.sign * direction * turn

    def pose_transition(self, label: str, action: int) -> np.ndarray:
        """p(pose(t+1) = j | pose(t) = i, a(t) = ``action``), (poses, poses), ``label`` in front."""
        r = self.responses[label]
        turn = self._turn(r, check_action(action, self.n_actions))
        out = np.zeros((self.poses, self.poses))
        for i in range(self.poses):
            out[i, (i + turn) % self.poses] += 1.0 - r.resist
            out[i, i] += r.resist
        return out

    def step(self, action: int) -> tuple[int, int, Info]:
        if self._closed:
            raise RuntimeError("the twins world is closed")
        a = check_action(action, self.n_actions)
        r = self.responses[self._object]
        if not (r.resist and float(self._rng.random()) < r.resist):
            self._pose = (self._pose + self._turn(r, a)) % self.poses
        return self._read(), 0, self._info()

    def close(self) -> None:
        self._closed = True
