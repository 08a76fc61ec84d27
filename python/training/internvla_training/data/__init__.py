"""Training data: MCAP episodes read through an embodiment's `[mcap]` map (the runtime's
alignment rule), per-frame samples with 50-step action chunks, grouped sampling, the robot:VQA
mix, a synthetic VQA set, and normalization statistics in the runtime's stats.json layout.

- mcap_episode: `read_episode` → AlignedEpisode; `EpisodeError` (names episode, topic, field).
- embodiment: `TrainingEmbodiment.load(embodiment.toml)`.
- dataset: `EpisodeDataset.from_mcap(paths, embodiment_toml)`.
- sampling: `GroupedSampler` (source weights, frames^γ), `RobotVqaMix` (fixed ratio).
- vqa: `SimVqaDataset`.
- stats: `compute_stats`, `write_stats`, `normalize` / `unnormalize`.
"""

from .dataset import HORIZON, VIDEO_OFFSETS, EpisodeDataset
from .embodiment import EmbodimentError, TrainingEmbodiment
from .mcap_episode import AlignedEpisode, EpisodeError, read_episode
from .sampling import GroupedSampler, RobotVqaMix
from .stats import compute_stats, feature_stats, normalize, unnormalize, write_stats
from .vqa import Interleaved, SimPlaceDataset, SimVqaDataset

__all__ = [
    "AlignedEpisode", "EmbodimentError", "EpisodeDataset", "EpisodeError", "GroupedSampler", "HORIZON",
    "Interleaved", "RobotVqaMix", "SimPlaceDataset", "SimVqaDataset", "TrainingEmbodiment", "VIDEO_OFFSETS", "compute_stats", "feature_stats",
    "normalize", "read_episode", "unnormalize", "write_stats",
]
