"""The two cameras of the reaching task, drawn with Pillow at 224×224 RGB uint8.

- top: a fixed camera above the table looking straight down; image x = world x, image up = world
  +y (away from the robot). It sees the whole table, every block and the arm. The arm is drawn
  translucent so it never hides a block's colour.
- wrist: a camera on the tool looking down, turned with the last link: image up is the direction
  the forearm points, the tool sits at `WRIST_TOOL_PIXEL` (below the centre, so the camera looks
  ahead of the tool), and the view spans `WRIST_SPAN` m. It is an affine resampling of a
  high-resolution picture of the table (the blocks do not move during an episode, so that picture
  is drawn once per scene), with the forearm and the tool ring drawn on top.

The scene is flat and high-contrast on purpose (saturated block colours on a dark slate table):
the demo policy is tiny and trained for minutes on a CPU.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw

from .scene import BLOCK_SIZE, COLOURS, Scene

IMAGE_SIZE = 224
# The top camera's view of the table plane (m): x in [-0.5, 0.5], y in [-0.2, 0.8].
TOP_X0, TOP_Y1, TOP_SPAN = -0.5, 0.8, 1.0
TABLE = (-0.46, -0.12, 0.46, 0.72)  # x0, y0, x1, y1 (m)
FLOOR_RGB = (28, 28, 32)
TABLE_RGB = (78, 84, 96)
ARM_RGBA = (235, 235, 235, 170)
JOINT_RGBA = (150, 150, 160, 220)
TOOL_RGB = (255, 255, 255)
LINK_WIDTH = 0.045  # m
TOOL_RING = 0.03    # m, radius of the ring drawn at the tool
CANVAS_SCALE = 512  # px per m of the wrist camera's source picture
WRIST_SPAN = 0.45   # m across the wrist image
WRIST_TOOL_PIXEL = (112.0, 160.0)


def _to_top(xy, scale: float = IMAGE_SIZE / TOP_SPAN) -> tuple[float, float]:
    return (float(xy[0]) - TOP_X0) * scale, (TOP_Y1 - float(xy[1])) * scale


def table_picture(scene: Scene, scale: float) -> Image.Image:
    """The table and its blocks seen from above at `scale` px/m over the top camera's area."""
    size = round(TOP_SPAN * scale)
    img = Image.new("RGB", (size, size), FLOOR_RGB)
    draw = ImageDraw.Draw(img)
    (tx0, ty0), (tx1, ty1) = _to_top(TABLE[0:2], scale), _to_top(TABLE[2:4], scale)
    draw.rectangle([tx0, ty1, tx1, ty0], fill=TABLE_RGB)
    half = BLOCK_SIZE / 2
    for b in scene.blocks:
        x0, y0 = _to_top((b.xy[0] - half, b.xy[1] + half), scale)
        x1, y1 = _to_top((b.xy[0] + half, b.xy[1] - half), scale)
        colour = COLOURS[b.colour]
        outline = tuple(int(c * 0.55) for c in colour)
        draw.rectangle([x0, y0, x1, y1], fill=colour, outline=outline, width=max(1, round(scale * 0.008)))
    return img


def _draw_arm(img: Image.Image, points_px: list[tuple[float, float]], px_per_m: float) -> Image.Image:
    """The arm as translucent links with joint discs and a tool ring (composited)."""
    overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    width = max(1, round(LINK_WIDTH * px_per_m))
    draw.line(points_px, fill=ARM_RGBA, width=width, joint="curve")
    r = width * 0.55
    for x, y in points_px[:-1]:
        draw.ellipse([x - r, y - r, x + r, y + r], fill=JOINT_RGBA)
    out = Image.alpha_composite(img.convert("RGBA"), overlay)
    draw = ImageDraw.Draw(out)
    x, y = points_px[-1]
    ring = TOOL_RING * px_per_m
    draw.ellipse([x - ring, y - ring, x + ring, y + ring], outline=TOOL_RGB, width=max(1, round(px_per_m * 0.008)))
    return out.convert("RGB")


class SceneRenderer:
    """Renders one scene's two cameras for any arm pose (the table picture is drawn once)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.top_background = table_picture(scene, IMAGE_SIZE / TOP_SPAN)
        self.canvas = table_picture(scene, CANVAS_SCALE)

    def top(self, arm_points: np.ndarray) -> np.ndarray:
        """Top camera: (224, 224, 3) uint8. `arm_points`: the arm polyline (m), base → tool."""
        pts = [_to_top(p) for p in arm_points]
        return np.asarray(_draw_arm(self.top_background, pts, IMAGE_SIZE / TOP_SPAN))

    def wrist(self, tool_xy, heading: float) -> np.ndarray:
        """Wrist camera at the tool (m), image up = `heading` (rad): (224, 224, 3) uint8."""
        px_per_m = IMAGE_SIZE / WRIST_SPAN
        u0, v0 = WRIST_TOOL_PIXEL
        c, s = math.cos(heading), math.sin(heading)
        # Output pixel (u, v) → wrist-frame point (right, ahead) = ((u-u0), (v0-v)) / px_per_m →
        # world = tool + ahead·(c, s) + right·(s, -c) → canvas pixel ((X-x0)·k, (y1-Y)·k).
        k = CANVAS_SCALE / px_per_m
        a, b = k * s, -k * c
        d, e = k * c, k * s
        cx = (float(tool_xy[0]) - TOP_X0) * CANVAS_SCALE - a * u0 - b * v0
        cy = (TOP_Y1 - float(tool_xy[1])) * CANVAS_SCALE - d * u0 - e * v0
        view = self.canvas.transform((IMAGE_SIZE, IMAGE_SIZE), Image.Transform.AFFINE, (a, b, cx, d, e, cy),
                                     resample=Image.Resampling.BILINEAR, fillcolor=FLOOR_RGB)
        # The forearm runs from the tool back down the image; the ring marks the tool.
        return np.asarray(_draw_arm(view, [(u0, float(IMAGE_SIZE) + 40.0), (u0, v0)], px_per_m))
