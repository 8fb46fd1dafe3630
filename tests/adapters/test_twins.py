"""The twins world: the contract, equal reading proportions, responses that differ."""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.adapters.sim.twins import CONTINGENT, TWINS, VARIANTS, TwinsWorld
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


def _reading_chain(world: TwinsWorld, label: str) -> np.ndarray:
    """p(pose' | pose) with ``label`` in front under uniformly random actions."""
    return sum(world.pose_transition(label, a) for a in range(world.n_actions)) / world.n_actions


def test_in_the_contingent_variant_every_object_has_the_same_chain_of_poses() -> None:
    world = TwinsWorld(variant="contingent")
    assert world.objects == tuple(CONTINGENT)
    chains = [_reading_chain(world, o) for o in world.objects]
    # under random actions the poses (so the readings, pose // 2 with the same noise) follow one
    # Markov chain for every object: reading-only models cannot tell them apart
    assert all(np.array_equal(chains[0], c) for c in chains[1:])
    # while each action turns every object differently (the contingencies)
    for a in range(world.n_actions):
        moves = [tuple(world.pose_transition(o, a)[0]) for o in world.objects]
        assert len(set(moves)) == len(moves), a
    # the twins are not like that: the heavy ball's chain stays put more often than the ball's
    twins = TwinsWorld()
    assert not np.array_equal(_reading_chain(twins, "ball"), _reading_chain(twins, "heavy ball"))
    assert np.array_equal(_reading_chain(twins, "block"), _reading_chain(twins, "mirror block"))


def test_the_pose_transitions_are_what_the_world_does() -> None:
    for variant in VARIANTS:
        world = TwinsWorld(noise=0.0, variant=variant)
        rng = np.random.default_rng(1)
        for label in world.objects:
            _, info = world.reset(seed=2, options={"object": label})
            seen = np.zeros((world.poses, world.poses))
            pose = int(info["raw"][0])
            for _ in range(4_000):
                a = int(rng.integers(4))
                _, _, info = world.step(a)
                nxt = int(info["raw"][0])
                seen[pose, nxt] += 1
                pose = nxt
            expected = _reading_chain(world, label)
            share = seen / seen.sum(axis=1, keepdims=True)
            assert share == pytest.approx(expected, abs=0.08), (variant, label)


def test_a_variant_refuses_the_objects_of_another_and_an_unknown_variant() -> None:
    world = TwinsWorld(variant="contingent")
    with pytest.raises(ValueError, match="allowed: block, mirror block, gear, mirror gear"):
        TwinsWorld(("ball",), variant="contingent")
    with pytest.raises(ValueError, match="allowed: twins, contingent"):
        TwinsWorld(variant="triplets")
    assert world.variant == "contingent"
