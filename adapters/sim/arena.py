"""The simulated agent in a circular arena (Maye & Engel, ICRA 2011, section III-A, Fig. 3a).

The agent stands at the centre of the arena and can only turn: 4 actions, about 5° or 15° to
the left (counter-clockwise) or right, with a little settable Gaussian noise. A distance sensor
looks along its heading; the reading is cast as a ray into a static pymunk space and binned into
5 values (the paper's 1..5 are 0..4 here):

* 0 *background*: the ray reaches the arena's edge without hitting anything.
* 1..4: the distance to the first surface hit, in bins from far (1) to close (4).

Two objects stand in the arena:

* a **pole**, a thin circle whose every echo falls into the closest bin, so it gives one
  binary reading (4, the paper's 5) and only within a narrow angular range (about 10°);
* a **wall**, a straight segment set at a slant, so its distance, and hence the reading, is
  graded (1..4) over about 40°.

The wall's near end stands at the pole's distance: where the pole passes in front of it their
readings coincide (Fig. 3d, t2). The pole can move counter-clockwise along its circle at a
settable speed (degrees per step). The simulated observer rewards (+1) every step that ends with
the agent facing the rewarded object (III-A-1); there are no penalties.

Units: lengths in arena units (the arena's radius is 100 by default), angles in radians in
``info`` and degrees in settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from sensorimotor.adapters.world import Info, check_action

__all__ = ["ARENA_ACTIONS", "ARENA_SENSORS", "ArenaGeometry", "ArenaWorld"]

ARENA_ACTIONS: tuple[str, ...] = ("little left", "hard left", "little right", "hard right")
ARENA_SENSORS: tuple[str, ...] = ("background", "far", "middle", "near", "close")
_OBJECTS = ("pole", "wall")


@dataclass(frozen=True)
class ArenaGeometry:
    """Where things stand in the arena and how distances are binned (section III-A-1).

    Angles in degrees, counter-clockwise from the x axis; lengths in arena units.
    ``bins`` are the upper edges of the close, near and middle bins; any hit beyond the last
    edge (up to ``radius``) reads "far".
    """

    radius: float = 100.0
    pole_distance: float = 50.0
    pole_width_deg: float = 10.0
    wall_center_deg: float = 90.0
    wall_width_deg: float = 40.0
    wall_near: float = 48.0
    wall_far: float = 92.0
    bins: tuple[float, float, float] = (52.0, 66.0, 80.0)

    def __post_init__(self) -> None:
        if not 0 < self.pole_width_deg < 180:
            raise ValueError(f"pole_width_deg must be in (0, 180), got {self.pole_width_deg}")
        if not 0 < self.pole_distance < self.radius:
            raise ValueError("the pole must stand inside the arena")
        if not 0 < self.wall_near <= self.wall_far < self.radius:
            raise ValueError("the wall must stand inside the arena, near end first")
        if list(self.bins) != sorted(self.bins) or self.bins[-1] >= self.radius:
            raise ValueError(f"bins must increase and stay below the radius, got {self.bins}")
        if self.pole_distance > self.bins[0]:
            raise ValueError("the pole must stand within the closest bin")

    @property
    def pole_radius(self) -> float:
        """Radius of the pole that a ray sees over ``pole_width_deg``."""
        return self.pole_distance * math.sin(math.radians(self.pole_width_deg / 2))


def _wrap(angle: float) -> float:
    """Wrap an angle in radians to (-pi, pi]."""
    wrapped = math.remainder(angle, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


def _polar(angle_deg: float, distance: float) -> tuple[float, float]:
    rad = math.radians(angle_deg)
    return (distance * math.cos(rad), distance * math.sin(rad))


class ArenaWorld:
    """The agent in the arena of section III-A: 4 turning actions, 5 distance readings.

    Parameters: ``geometry`` (:class:`ArenaGeometry`); ``turn_small_deg``/``turn_large_deg``
    (the nominal turns, 5° and 15°); ``turn_noise_deg`` (standard deviation of the Gaussian
    noise added to every turn); ``pole_speed_deg`` (counter-clockwise motion of the pole per
    step, 0 = still); ``rewarded`` ("pole", "wall" or None: what the observer rewards).
    ``pole_speed_deg`` and ``rewarded`` may be changed between steps (phases of an experiment).

    ``reset`` options: ``"heading"`` and ``"pole_angle"`` (radians); by default the heading is
    drawn uniformly and the pole starts at -pi (Fig. 3d).

    ``info`` keys: ``object`` ("pole", "wall" or None: what the ray hits), ``action_mask`` (all
    True), ``raw`` ([distance], ``inf`` for background), ``heading`` and ``pole_angle`` (radians
    in (-pi, pi]). :meth:`probe` reads the ground truth along any heading without acting.
    """

    name = "arena"
    n_actions = 4
    n_sensors = 5
    action_labels = ARENA_ACTIONS
    sensor_labels = ARENA_SENSORS

    def __init__(
        self,
        *,
        geometry: ArenaGeometry | None = None,
        turn_small_deg: float = 5.0,
        turn_large_deg: float = 15.0,
        turn_noise_deg: float = 1.0,
        pole_speed_deg: float = 0.0,
        rewarded: str | None = "pole",
    ) -> None:
        if turn_noise_deg < 0:
            raise ValueError(f"turn_noise_deg must be >= 0, got {turn_noise_deg}")
        self.geometry = geometry if geometry is not None else ArenaGeometry()
        small, large = math.radians(turn_small_deg), math.radians(turn_large_deg)
        self._turns = (small, large, -small, -large)
        self._turn_noise = math.radians(turn_noise_deg)
        self.pole_speed_deg = pole_speed_deg
        self.rewarded = rewarded
        self._space = pymunk.Space()
        self._pole_body = pymunk.Body(body_type=pymunk.Body.STATIC)
        self._labels: dict[pymunk.Shape, str] = {}
        self._filter = pymunk.ShapeFilter()
        self._build()
        self._rng: np.random.Generator | None = None
        self._heading = 0.0
        self._pole_angle = -math.pi
        self._closed = False

    # -- settings -------------------------------------------------------------------------
    @property
    def rewarded(self) -> str | None:
        """The object the observer rewards the agent for facing, or None (no rewards)."""
        return self._rewarded

    @rewarded.setter
    def rewarded(self, label: str | None) -> None:
        if label is not None and label not in _OBJECTS:
            raise ValueError(f"rewarded must be one of {_OBJECTS} or None, got {label!r}")
        self._rewarded = label

    # -- geometry -------------------------------------------------------------------------
    def _build(self) -> None:
        geo = self.geometry
        wall = pymunk.Segment(
            self._space.static_body,
            _polar(geo.wall_center_deg - geo.wall_width_deg / 2, geo.wall_near),
            _polar(geo.wall_center_deg + geo.wall_width_deg / 2, geo.wall_far),
            0.0,
        )
        pole = pymunk.Circle(self._pole_body, geo.pole_radius)
        self._space.add(wall, self._pole_body, pole)
        self._labels = {wall: "wall", pole: "pole"}

    def _place_pole(self, angle: float) -> None:
        self._pole_angle = _wrap(angle)
        d = self.geometry.pole_distance
        self._pole_body.position = (d * math.cos(self._pole_angle), d * math.sin(self._pole_angle))
        self._space.reindex_shapes_for_body(self._pole_body)

    def probe(self, heading: float) -> tuple[int, str | None, float]:
        """Ground truth: (reading, object label, distance) along ``heading`` (radians).

        The distance is ``math.inf`` when the ray reaches the arena's edge (background).
        """
        radius = self.geometry.radius
        end = (radius * math.cos(heading), radius * math.sin(heading))
        hit = self._space.segment_query_first((0.0, 0.0), end, 0.0, self._filter)
        if hit is None:
            return 0, None, math.inf
        distance = hit.alpha * radius
        bins = self.geometry.bins
        if distance < bins[0]:
            reading = 4
        elif distance < bins[1]:
            reading = 3
        elif distance < bins[2]:
            reading = 2
        else:
            reading = 1
        return reading, self._labels[hit.shape], distance

    # -- contract -------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, Info]:
        """Start an episode; the heading is random unless ``options["heading"]`` is given."""
        options = dict(options or {})
        unknown = set(options) - {"heading", "pole_angle"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        self._rng = np.random.default_rng(seed)
        heading = options.get("heading")
        if heading is None:
            heading = self._rng.uniform(-math.pi, math.pi)
        self._heading = _wrap(float(heading))
        self._place_pole(float(options.get("pole_angle", -math.pi)))
        self._closed = False
        reading, _, info = self._observe()
        return reading, info

    def step(self, action: int) -> tuple[int, int, Info]:
        """Turn by the chosen amount (plus noise), move the pole, read the sensor."""
        if self._closed or self._rng is None:
            raise RuntimeError("ArenaWorld.step called before reset (or after close)")
        action = check_action(action, self.n_actions)
        turn = self._turns[action]
        if self._turn_noise > 0:
            turn += self._turn_noise * float(self._rng.standard_normal())
        self._heading = _wrap(self._heading + turn)
        if self.pole_speed_deg:
            self._place_pole(self._pole_angle + math.radians(self.pole_speed_deg))
        return self._observe()

    def _observe(self) -> tuple[int, int, Info]:
        reading, label, distance = self.probe(self._heading)
        feedback = 1 if label is not None and label == self._rewarded else 0
        info: Info = {
            "object": label,
            "action_mask": (True, True, True, True),
            "raw": [distance],
            "heading": self._heading,
            "pole_angle": self._pole_angle,
        }
        return reading, feedback, info

    def close(self) -> None:
        """Mark the world closed; safe to call twice. ``reset`` opens it again."""
        self._closed = True
