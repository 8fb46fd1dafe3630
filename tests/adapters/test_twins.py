"""The twins world: the contract, equal reading proportions, responses that differ."""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.adapters.sim.twins import TWINS, TwinsWorld
from sensorimotor.adapters.world import check_world


def test_it_follows_the_world_contract() -> None:
    check_world(TwinsWorld())


def _readings(label: str, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Face counts, and counts of (s, a, s'), under random actions with ``label`` in front."""
    world = TwinsWorld()
    rng = np.random.default_rng(seed)
    s, _ = world.reset(seed=seed, options={"object": label})
    faces = np.zeros(5)
    smc = np.zeros((5, 4, 5))
    for _ in range(steps):
        a = int(rng.integers(4))
        s2, feedback, info = world.step(a)
        assert feedback == 0 and info["object"] == label
        faces[s2] += 1
        smc[s, a, s2] += 1
        s = s2
    return faces / steps, smc


def test_readings_occur_in_the_same_proportions_for_every_object() -> None:
    for label in TWINS:
        share, _ = _readings(label, 20_000)
        assert share == pytest.approx(np.full(5, 0.2), abs=0.015), label


def test_twins_differ_in_their_responses() -> None:
    _, block = _readings("block", 5_000)
    _, mirror = _readings("mirror block", 5_000)
    _, ball = _readings("ball", 5_000)
    _, heavy = _readings("heavy ball", 5_000)
    # a hard push left from face 3: the block turns to face 2, the mirror block to face 4
    assert block[2, 1].argmax() == 1 and mirror[2, 1].argmax() == 3
    # a hard push: the ball always leaves its face, the heavy ball mostly stays
    assert ball[2, 3, 2] / ball[2, 3].sum() < 0.1
    assert heavy[2, 3, 2] / heavy[2, 3].sum() > 0.5


def test_bad_settings_are_refused_with_what_is_allowed() -> None:
    with pytest.raises(ValueError, match="allowed"):
        TwinsWorld(("block", "cup"))
    with pytest.raises(ValueError, match="allowed"):
        TwinsWorld(noise=1.5)
    with pytest.raises(ValueError, match="multiple of 5"):
        TwinsWorld(poses=7)
    world = TwinsWorld()
    world.reset(seed=0)
    with pytest.raises(ValueError, match="allowed"):
        world.place_object("cup")
