"""A synthetic planar-arm reaching task: the demo policy's training data and its closed-loop test.

- arm: the URDF (assets/planar_arm.urdf) parsed into a planar chain: limits, FK, IK.
- scene: blocks on six table places, instructions, the held-out colour–place bindings, VQA pairs.
- render: the top and wrist cameras (Pillow, 224×224 RGB).
- sim: `PlanarArmSim` (commanded joint positions → clamped, rate-limited motion) and the expert.
- episodes: expert episodes as ROS 2 MCAP files with their embodiment.toml (`generate_episodes`).
"""

from .arm import URDF_PATH, PlanarArm, PlanarJoint, load_arm
from .scene import (BLOCK_SIZE, COLOURS, COLUMNS, HELDOUT_BINDINGS, ROWS, SUCCESS_RADIUS, Block, Scene,
                    instruction_for, sample_scene, vqa_pairs)
from .sim import CAMERAS, RATE_HZ, Observation, PlanarArmSim

__all__ = [
    "BLOCK_SIZE", "Block", "CAMERAS", "COLOURS", "COLUMNS", "HELDOUT_BINDINGS", "Observation", "PlanarArm",
    "PlanarArmSim", "PlanarJoint", "RATE_HZ", "ROWS", "SUCCESS_RADIUS", "Scene", "URDF_PATH", "instruction_for",
    "load_arm", "sample_scene", "vqa_pairs",
]
