"""`EpisodeDataset`: per-frame training samples from MCAP episodes, read through the embodiment's
`[mcap]` map with the same alignment rule as the runtime's replay (see mcap_episode).

A sample (frame k of an episode):

    {"images": {camera: uint8 (H, W, 3)}     # in the embodiment's camera (= view slot) order
     "state": float32 (S,)                   # raw (unnormalized), the map's joint order
     "actions": float32 (horizon, A)         # the recorded actions at frames k … k+horizon-1,
                                             #   padded by repeating the last recorded one
     "action_is_pad": bool (horizon,)        # True where padded
     "video": uint8 (len(video_offsets), H, W, 3)  # camera slot 0 at k + offset (clamped to the end)
     "video_is_pad": bool (len(video_offsets),)
     "task": str, "episode": str, "frame": int, "source": str}

Nothing is dropped silently: grid times the alignment skips (a source further than
`max_skew_ms`, no instruction yet, and with on_nonfinite="skip" NaN values) and frames without a
recorded action are counted by reason in `skipped` (and in `report()`); episodes that cannot be
read raise `EpisodeError` naming the episode, topic and field.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .embodiment import EmbodimentError, TrainingEmbodiment
from .mcap_episode import AlignedEpisode, EpisodeError, read_episode

HORIZON = 50
VIDEO_OFFSETS = (0, 12, 25, 37, 50)  # the official video target's chunk offsets (spec §7)


@dataclass(frozen=True)
class FrameRef:
    episode: int
    frame: int


class EpisodeDataset:
    def __init__(self, episodes: list[AlignedEpisode], embodiment: TrainingEmbodiment, *, horizon: int = HORIZON,
                 video_offsets: tuple[int, ...] = VIDEO_OFFSETS, sources: list[str] | None = None,
                 skipped: Counter | None = None):
        self.episodes = episodes
        self.embodiment = embodiment
        self.horizon = int(horizon)
        self.video_offsets = tuple(video_offsets)
        self.sources = sources or [_default_source(ep) for ep in episodes]
        self.skipped: Counter = Counter(skipped or {})
        self.index: list[FrameRef] = []
        for e, ep in enumerate(episodes):
            for reason, n in ep.skipped.items():
                self.skipped[reason] += n
            for k in range(len(ep)):
                if ep.has_action[k]:
                    self.index.append(FrameRef(e, k))
                else:
                    self.skipped["no recorded action within max_skew_ms"] += 1

    @classmethod
    def from_mcap(cls, paths, embodiment_toml: str | Path, *, horizon: int = HORIZON,
                  video_offsets: tuple[int, ...] = VIDEO_OFFSETS, on_nonfinite: str = "error",
                  sources: list[str] | None = None) -> "EpisodeDataset":
        """Reads every episode (a list of .mcap paths, or folders of them) with the embodiment's
        `[mcap]` map. `sources`: a source name per episode for grouped sampling (default: the
        episode's folder name)."""
        embodiment = (embodiment_toml if isinstance(embodiment_toml, TrainingEmbodiment)
                      else TrainingEmbodiment.load(embodiment_toml))
        if embodiment.mcap.get("action") is None:
            raise EmbodimentError(f"embodiment {embodiment.origin}: [mcap.action] is not mapped; training needs the "
                                  f"recorded actions (topic, field, names)")
        files = _episode_files(paths)
        if sources is not None and len(sources) != len(files):
            raise ValueError(f"{len(sources)} source names for {len(files)} episodes")
        episodes = [read_episode(p, embodiment.mcap, state_dim=embodiment.state_dim,
                                 action_dim=embodiment.action_dim, on_nonfinite=on_nonfinite) for p in files]
        widths = {(ep.states.shape[1], ep.actions.shape[1]) for ep in episodes}
        if len(widths) > 1:
            by = {ep.name: (ep.states.shape[1], ep.actions.shape[1]) for ep in episodes}
            raise EpisodeError(files[0], f"episodes disagree on (state, action) widths: {by}")
        return cls(episodes, embodiment, horizon=horizon, video_offsets=video_offsets, sources=sources)

    # ------------------------------------------------------------------------------ samples

    def __len__(self) -> int:
        return len(self.index)

    @property
    def state_dim(self) -> int:
        return int(self.episodes[0].states.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.episodes[0].actions.shape[1])

    def frames_per_episode(self) -> list[int]:
        counts = [0] * len(self.episodes)
        for ref in self.index:
            counts[ref.episode] += 1
        return counts

    def source_of(self, i: int) -> str:
        return self.sources[self.index[i].episode]

    def action_chunk(self, ep: AlignedEpisode, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Recorded actions k … k+horizon-1 and the pad mask. The chunk ends early at the episode's
        end or at a frame without a recorded action; the rest repeats the last recorded action."""
        end = k
        while end < len(ep) and end < k + self.horizon and ep.has_action[end]:
            end += 1
        real = ep.actions[k:end]
        pad = self.horizon - len(real)
        actions = np.concatenate([real, np.repeat(real[-1:], pad, axis=0)]) if pad else real
        is_pad = np.arange(self.horizon) >= len(real)
        return actions.astype(np.float32), is_pad

    def __getitem__(self, i: int) -> dict:
        ref = self.index[i]
        ep = self.episodes[ref.episode]
        k = ref.frame
        actions, is_pad = self.action_chunk(ep, k)
        first = self.embodiment.cameras[0]
        video_frames = [min(k + o, len(ep) - 1) for o in self.video_offsets]
        sample = {
            "images": {cam: ep.image(cam, k) for cam in self.embodiment.cameras if cam in ep.cameras},
            "state": ep.states[k].astype(np.float32),
            "actions": actions,
            "action_is_pad": is_pad,
            "task": ep.instructions[k],
            "episode": ep.name,
            "frame": k,
            "source": self.sources[ref.episode],
        }
        if self.video_offsets and first in ep.cameras:
            sample["video"] = np.stack([ep.image(first, j) for j in video_frames])
            sample["video_is_pad"] = np.array([k + o > len(ep) - 1 for o in self.video_offsets])
        return sample

    def all_states(self) -> np.ndarray:
        return np.concatenate([ep.states for ep in self.episodes]).astype(np.float64)

    def all_actions(self) -> np.ndarray:
        return np.concatenate([ep.actions[ep.has_action] for ep in self.episodes]).astype(np.float64)

    def action_chunks(self) -> np.ndarray:
        """Every sample's action chunk (N, horizon, A), e.g. for fitting the FAST tokenizer."""
        return np.stack([self.action_chunk(self.episodes[r.episode], r.frame)[0] for r in self.index])

    def report(self) -> str:
        """One line: samples, episodes, and the skipped grid times / frames by reason."""
        skipped = ", ".join(f"{n}× {r}" for r, n in sorted(self.skipped.items())) or "none"
        return f"{len(self)} samples from {len(self.episodes)} episodes; skipped: {skipped}"


def _default_source(ep: AlignedEpisode) -> str:
    return ep.path.parent.name or "episodes"


def _episode_files(paths) -> list[Path]:
    if isinstance(paths, (str, Path)):
        paths = [paths]
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise EpisodeError(p, "a folder without .mcap episodes")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise EpisodeError(p, "no such episode file or folder")
    if not files:
        raise ValueError("no episodes given")
    return files
