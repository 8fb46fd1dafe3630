"""The pusher's ultrasound distance sensor (Maye & Engel, ICRA 2011, section III-B-1).

One reading is a pymunk ray cast from the sensor straight ahead (+y) against the objects' real
outlines. Ultrasound echoes badly off oblique surfaces, and that is what makes a curved can face
read "uneven" and a flat box face "even" (footnote 1), so the noise grows with the angle of
incidence between the ray and the surface normal (taken from the ray cast):

    reading = distance + N(0, (noise_cm + oblique_noise_cm * sin(incidence))**2)

Beyond ``max_incidence_deg`` the echo misses the sensor altogether and, as beyond
``max_range_cm``, the reading is ``math.inf`` (no echo). ``resolution_cm > 0`` rounds readings
to that step (a LEGO sensor reports whole centimetres). All readings are in centimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from sensorimotor.adapters.sim.objects import OBJECT_CATEGORY

__all__ = ["Sonar", "SonarConfig"]


@dataclass(frozen=True)
class SonarConfig:
    """Settings of the simulated ultrasound sensor (cm, degrees)."""

    n_samples: int = 10
    max_range_cm: float = 60.0
    noise_cm: float = 0.1
    oblique_noise_cm: float = 1.0
    max_incidence_deg: float = 70.0
    resolution_cm: float = 0.0

    def __post_init__(self) -> None:
        if self.n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")
        if self.max_range_cm <= 0:
            raise ValueError(f"max_range_cm must be > 0, got {self.max_range_cm}")
        if self.noise_cm < 0 or self.oblique_noise_cm < 0 or self.resolution_cm < 0:
            raise ValueError("noise and resolution must be >= 0")
        if not 0 < self.max_incidence_deg <= 90:
            raise ValueError(f"max_incidence_deg must be in (0, 90], got {self.max_incidence_deg}")


class Sonar:
    """Reads distances straight ahead in a pymunk space, seeing table objects only."""

    def __init__(self, config: SonarConfig) -> None:
        self.config = config
        self._filter = pymunk.ShapeFilter(mask=OBJECT_CATEGORY)
        self._min_cos = math.cos(math.radians(config.max_incidence_deg))

    def read(
        self, space: pymunk.Space, origin: tuple[float, float], rng: np.random.Generator
    ) -> float:
        """One reading in cm from ``origin`` along +y; ``math.inf`` means no echo."""
        cfg = self.config
        x, y = origin
        hit = space.segment_query_first((x, y), (x, y + cfg.max_range_cm), 0.0, self._filter)
        if hit is None:
            return math.inf
        cos_incidence = -float(hit.normal.y)
        if cos_incidence < self._min_cos:
            return math.inf
        sin_incidence = math.sqrt(max(0.0, 1.0 - cos_incidence * cos_incidence))
        sigma = cfg.noise_cm + cfg.oblique_noise_cm * sin_incidence
        distance = hit.alpha * cfg.max_range_cm + sigma * float(rng.standard_normal())
        if cfg.resolution_cm > 0:
            distance = round(distance / cfg.resolution_cm) * cfg.resolution_cm
        return max(0.0, distance)
