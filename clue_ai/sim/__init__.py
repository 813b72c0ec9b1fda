"""The physics-simulated benchmark dataset: pybullet scenes where every anomaly is caused, not painted in.

``simulate_episode`` gives one episode in memory; ``generate_dataset`` writes a native dataset.
"""

from clue_ai.sim import _quiet_import  # noqa: F401  (first: pybullet's banner stays off the console)
from clue_ai.sim.generate import PAPER_COUNTS, generate_dataset, parse_counts, plan
from clue_ai.sim.scenarios import CLASSES, TASKS
from clue_ai.sim.simulate_one import SimConfig, simulate_episode

__all__ = [
    "CLASSES",
    "PAPER_COUNTS",
    "TASKS",
    "SimConfig",
    "generate_dataset",
    "parse_counts",
    "plan",
    "simulate_episode",
]
