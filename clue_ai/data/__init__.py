"""The data contract (:class:`Episode`) and the native on-disk dataset format."""

from clue_ai.data.episode import MODALITIES, PROPRIO_CHANNELS, Episode
from clue_ai.data.native import Dataset, DatasetInfo, DatasetWriter, EpisodeMeta, LazyFrames
from clue_ai.data.validate import episode_problems

__all__ = [
    "MODALITIES",
    "PROPRIO_CHANNELS",
    "Dataset",
    "DatasetInfo",
    "DatasetWriter",
    "Episode",
    "EpisodeMeta",
    "LazyFrames",
    "episode_problems",
]
