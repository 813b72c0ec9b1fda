"""Nominal variation of the simulated robot: regrasps and open-fingered pushes happen in every class with the
documented probabilities, and a nominal episode with a regrasp still ends in a successful task."""

from __future__ import annotations

import numpy as np
import pytest

from clue_ai.sim import SimConfig, simulate_episode
from clue_ai.sim.scenarios import OPEN_PUSH_PROBABILITY, REGRASP_PROBABILITY, TASKS, build
from clue_ai.sim.world import World

SMALL = SimConfig(width=160, height=120, depth=False)
SEEDS = range(8)


def _variations(label: str, task: str) -> list[dict]:
    out = []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        world = World(rng, 1 / 240)
        try:
            out.append(build(world, rng, label, task).variation)
        finally:
            world.close()
    return out


@pytest.fixture(scope="module")
def variations() -> dict[tuple[str, str], list[dict]]:
    return {(label, task): _variations(label, task) for label, tasks in TASKS.items() for task in tasks}


def test_regrasps_happen_in_every_class_with_the_documented_probability(variations) -> None:
    for label in TASKS:
        kinds = [k for (lb, _), runs in variations.items() if lb == label for run in runs for k in run["regrasps"]]
        if label == "OTA":  # pushes only: nothing is grasped
            assert kinds == []
            continue
        share = np.mean([k != "none" for k in kinds])
        # 8 scenes per task, 1-2 grasps each: a binomial share within about three standard errors
        spread = 3 * np.sqrt(REGRASP_PROBABILITY * (1 - REGRASP_PROBABILITY) / len(kinds))
        assert abs(share - REGRASP_PROBABILITY) < spread, (label, share, len(kinds))
        assert {"miss", "readjust"} & set(kinds), label


def test_pushes_are_done_with_open_or_closed_fingers_in_every_pushing_class(variations) -> None:
    for label in ("SAFE", "LOC", "DIS", "OTA"):
        fingers = [run["push_fingers"] for run in variations[(label, "push")]]
        assert set(fingers) == {"open", "closed"}, (label, fingers)
    every = [run["push_fingers"] for (_, task), runs in variations.items() if task == "push" for run in runs]
    assert abs(np.mean([f == "open" for f in every]) - OPEN_PUSH_PROBABILITY) < 0.2


@pytest.mark.parametrize(("seed", "kind"), [(1, "miss"), (3, "readjust")])
def test_a_nominal_pick_place_with_a_regrasp_still_succeeds(seed: int, kind: str) -> None:
    episode = simulate_episode("SAFE", seed, "ep", "pick-place", SMALL)
    assert episode.meta["robot"]["variation"]["regrasps"] == [kind]
    assert episode.meta["attempt"] == 0  # the judge accepted it: the object was grasped and put down
    grasps = episode.meta["robot"]["grasps"]
    assert [g["object"] for g in grasps] == ["target"]
    # the fumble before the final grasp reads on the gripper: a close (on air for a miss, on the object for a
    # readjust, squeezing it), then the fingers reopen
    times, (openness, force) = episode.proprio_times, episode.proprio.T
    fumble = (times > episode.meta["recording"]["lead_in_s"]) & (times < grasps[0]["time"] - 0.3)
    closed = np.flatnonzero(fumble & (openness < 0.7))
    assert len(closed) and openness[closed[0] :][fumble[closed[0] :]].max() > openness[closed].min() + 0.15
    if kind == "miss":
        assert openness[closed].min() < 0.35 and np.median(force[closed]) < 2.0
    else:
        assert force[closed].max() > 5.0
    regrasp = [t for t, name in episode.meta["robot"]["actions"] if name == "regrasp"]
    assert len(regrasp) == 2 and regrasp[1] < grasps[0]["time"]


def test_an_open_fingered_push_still_overturns_a_tall_object() -> None:
    episode = simulate_episode("OTA", 3, "ep", "push", SMALL)
    assert episode.meta["robot"]["variation"]["push_fingers"] == "open"
    assert episode.meta["outcome"]["target_final_tilt_deg"] > 60
    pushing = [t for t, name in episode.meta["robot"]["actions"] if name == "push"]
    during = (episode.proprio_times > pushing[1]) & (episode.proprio_times < pushing[2])
    assert np.median(episode.proprio[during, 0]) > 0.9  # the fingers stayed open
