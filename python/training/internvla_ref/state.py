"""State text of the A1.5 prompt, as `InternVLAA15ChatProcessorTransformFn._encode_state` builds it.

Official steps: pad the normalized float32 state with zeros to `max_state_dim` (32; a longer state is
kept whole), divide by 3 in float32, `np.digitize(u, np.linspace(-1, 1, 257)[:-1]) - 1`, join the
integers with single spaces after "State: ".

One deliberate difference: the official code turns NaN into bin 255 and +-inf into 255 / -1 without a
word; this reference (and the Rust port) refuses non-finite values.
"""

from __future__ import annotations

import numpy as np

BIN_EDGES = np.linspace(-1, 1, 257)[:-1]
MAX_STATE_DIM = 32


def padded_state(state, max_state_dim: int = MAX_STATE_DIM) -> np.ndarray:
    s = np.asarray(state, dtype=np.float32).reshape(-1)
    if not np.all(np.isfinite(s)):
        bad = int(np.flatnonzero(~np.isfinite(s))[0])
        raise ValueError(f"state[{bad}] = {s[bad]} is not finite")
    if s.shape[0] < max_state_dim:
        s = np.pad(s, (0, max_state_dim - s.shape[0]))
    return s


def state_bins(state, max_state_dim: int = MAX_STATE_DIM) -> list[int]:
    u = padded_state(state, max_state_dim) / 3  # float32 / int stays float32, as in the official code
    return [int(b) for b in np.digitize(u, bins=BIN_EDGES) - 1]


def format_state(bins) -> str:
    return " ".join(map(str, bins))


def state_text(state, max_state_dim: int = MAX_STATE_DIM) -> str:
    return "State: " + format_state(state_bins(state, max_state_dim))


def bin_margin(normalized) -> float:
    """Smallest distance of s/3 to a bin edge (where a different rounding could flip a bin); the
    fixture scripts keep it well above f32 noise."""
    u = np.asarray(normalized, dtype=np.float64) / 3
    return float(np.abs(u[:, None] - np.append(BIN_EDGES, 1.0)[None, :]).min())
