"""Camera frames as the bytes a recorder stores, made from one RGB uint8 array, and the RGB frame a
correct decoder must give back.

Raw encodings (sensor_msgs/msg/Image and foxglove.RawImage): rgb8, bgr8, rgba8, bgra8 (alpha 255) and
mono8 (the frame's luma, Pillow's ITU-R 601-2 `convert("L")`; it decodes to a gray RGB frame, R = G = B).
Rows may carry padding (step > width × channels), as some drivers write. Compressed: jpeg and png
through Pillow; png decodes back exactly, jpeg to what Pillow's decoder gives.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from PIL import Image

RAW_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
COMPRESSED_FORMATS = ("jpeg", "png")
CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"an RGB frame is uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    return rgb


def gray(rgb: np.ndarray) -> np.ndarray:
    """The mono8 plane of a frame (H, W)."""
    return np.asarray(Image.fromarray(check_rgb(rgb), "RGB").convert("L"))


@dataclass(frozen=True)
class RawImage:
    """The fields of a raw image message."""
    height: int
    width: int
    encoding: str
    step: int
    data: bytes


def raw_image(rgb: np.ndarray, encoding: str, row_padding: int = 0) -> RawImage:
    """A raw image in `encoding`, each row followed by `row_padding` zero bytes."""
    rgb = check_rgb(rgb)
    h, w, _ = rgb.shape
    if encoding == "rgb8":
        pix = rgb
    elif encoding == "bgr8":
        pix = rgb[:, :, ::-1]
    elif encoding in ("rgba8", "bgra8"):
        base = rgb if encoding == "rgba8" else rgb[:, :, ::-1]
        pix = np.concatenate([base, np.full((h, w, 1), 255, np.uint8)], axis=2)
    elif encoding == "mono8":
        pix = gray(rgb)[:, :, None]
    else:
        raise ValueError(f"raw encoding {encoding!r} is not one of {RAW_ENCODINGS}")
    rows = np.ascontiguousarray(pix).reshape(h, w * CHANNELS[encoding])
    if row_padding:
        rows = np.concatenate([rows, np.zeros((h, row_padding), np.uint8)], axis=1)
    return RawImage(height=h, width=w, encoding=encoding, step=rows.shape[1], data=rows.tobytes())


def decoded_raw(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """What decoding `raw_image(rgb, encoding)` must give: the frame itself, or its gray for mono8."""
    rgb = check_rgb(rgb)
    if encoding == "mono8":
        return np.repeat(gray(rgb)[:, :, None], 3, axis=2)
    if encoding not in RAW_ENCODINGS:
        raise ValueError(f"raw encoding {encoding!r} is not one of {RAW_ENCODINGS}")
    return rgb.copy()


def compress(rgb: np.ndarray, fmt: str, quality: int = 90) -> bytes:
    """JPEG (4:2:0, Pillow's default subsampling) or PNG bytes of a frame."""
    buf = io.BytesIO()
    img = Image.fromarray(check_rgb(rgb), "RGB")
    if fmt == "jpeg":
        img.save(buf, format="JPEG", quality=quality)
    elif fmt == "png":
        img.save(buf, format="PNG", optimize=False)
    else:
        raise ValueError(f"compressed format {fmt!r} is not one of {COMPRESSED_FORMATS}")
    return buf.getvalue()


def decode_compressed(data: bytes) -> np.ndarray:
    """Pillow's RGB decode of compressed bytes."""
    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


def decode_raw(height: int, width: int, encoding: str, step: int, data: bytes) -> np.ndarray:
    """An independent decoder of raw images into RGB (used to read episodes back)."""
    c = CHANNELS[encoding]
    rows = np.frombuffer(data, np.uint8)
    if rows.size != height * step:
        raise ValueError(f"data is {rows.size} bytes, height × step = {height * step}")
    pix = rows.reshape(height, step)[:, : width * c].reshape(height, width, c)
    if encoding == "mono8":
        return np.repeat(pix, 3, axis=2)
    if encoding.startswith("bgr"):
        pix = pix[:, :, 2::-1]
    return np.ascontiguousarray(pix[:, :, :3])
