"""Normalization statistics from the data, in the `stats.json` layout the runtime reads
(crates/runtime/src/stats.rs; official_model.md §2.3):

    {robot: {feature: {"mean": [...], "std": [...], "min": [...], "max": [...],
                       "q01": [...], "q99": [...], "count": [N]}}}

Values are per raw dimension, in the map's (un-reordered, un-padded) order, over every aligned
frame's state and every recorded action. The normalization the runtime applies with them is
`normalize` below (mean_std: (x - mean) / (std + 1e-6))."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

EPS = 1e-6


def feature_stats(values: np.ndarray) -> dict[str, list[float]]:
    """Statistics of (N, D) values, float64."""
    values = np.asarray(values, np.float64)
    if values.ndim != 2 or values.shape[0] == 0:
        raise ValueError(f"statistics need (N > 0, D) values, got shape {values.shape}")
    return {"mean": values.mean(0).tolist(), "std": values.std(0).tolist(),
            "min": values.min(0).tolist(), "max": values.max(0).tolist(),
            "q01": np.quantile(values, 0.01, axis=0).tolist(), "q99": np.quantile(values, 0.99, axis=0).tolist(),
            "count": [int(values.shape[0])]}


def _split(values: np.ndarray, features: tuple[str, ...], widths: dict[str, int] | None, side: str) -> dict:
    if len(features) == 1:
        return {features[0]: feature_stats(values)}
    if not widths or any(f not in widths for f in features):
        raise ValueError(f"{side} has features {list(features)}: give feature_widths for each to split the "
                         f"{values.shape[1]} dims")
    if sum(widths[f] for f in features) != values.shape[1]:
        raise ValueError(f"{side}: feature widths {widths} do not add up to {values.shape[1]}")
    out, start = {}, 0
    for f in features:
        out[f] = feature_stats(values[:, start:start + widths[f]])
        start += widths[f]
    return out


def compute_stats(dataset, feature_widths: dict[str, int] | None = None) -> dict:
    """`{robot: {state feature: stats, action feature: stats}}` of an EpisodeDataset."""
    emb = dataset.embodiment
    robot = {**_split(dataset.all_states(), emb.state_features, feature_widths, "state"),
             **_split(dataset.all_actions(), emb.action_features, feature_widths, "action")}
    return {emb.robot: robot}


def write_stats(stats: dict, path: str | Path) -> Path:
    """Writes stats.json through a temp file and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".stats.", suffix=".json", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(stats, f, indent=2)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    return path


def merge_stats(base: dict, extra: dict) -> dict:
    """A stats.json dict with `extra`'s robots added (or replaced)."""
    return {**base, **extra}


def normalize(values, feature: dict, mode: str = "mean_std") -> np.ndarray:
    """The runtime's normalization (crates/runtime/src/normalize.rs) of raw values."""
    x = np.asarray(values, np.float64)
    if mode == "mean_std":
        return ((x - np.asarray(feature["mean"])) / (np.asarray(feature["std"]) + EPS)).astype(np.float32)
    lo, hi = ("min", "max") if mode == "min_max" else ("q01", "q99")
    lo, hi = np.asarray(feature[lo]), np.asarray(feature[hi])
    return (2 * (x - lo) / (hi - lo + EPS) - 1).astype(np.float32)


def unnormalize(values, feature: dict, mode: str = "mean_std") -> np.ndarray:
    x = np.asarray(values, np.float64)
    if mode == "mean_std":
        return (x * (np.asarray(feature["std"]) + EPS) + np.asarray(feature["mean"])).astype(np.float32)
    lo, hi = ("min", "max") if mode == "min_max" else ("q01", "q99")
    lo, hi = np.asarray(feature[lo]), np.asarray(feature[hi])
    return ((x + 1) * (hi - lo + EPS) / 2 + lo).astype(np.float32)
