"""`PlanarArmSim`: the reaching task's simulator, stepped at the control rate from commanded joint
positions, and the scripted expert that demonstrates it.

Stepping (one control period dt = 1 / rate_hz): the command is clamped to the URDF position
limits, then the joints move towards it by at most velocity_limit · dt each (an ideal position
servo with the URDF's velocity limit), and the result is clamped to the position limits again. A
command within both limits is reached exactly in one step.

Action representation: absolute commanded joint positions (what `JointState.position` on the
command topic carries). A predicted chunk's later entries then converge to one joint vector, the
inverse kinematics of the named block, which depends on the images and the instruction only;
errors do not accumulate across re-plans (a delta chunk would add the state at every re-plan), and
a poor prediction is still made safe by the simulator's clamps.

The expert (`expert_command`) is Markov: from the current joints q and the goal q* (IK of the
named block's centre) it commands q + clip(GAIN · (q* - q), ±SPEED_FRACTION · v_max · dt), a
saturated proportional approach: 60 % of the URDF velocity limit far from the goal (commands
are then always reached exactly), a smooth exponential settle near it (about 16 periods to the
block on average). Every chunk of its commands is therefore a function of (q, q*) alone, which a
policy can learn from the state and the images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm import PlanarArm, load_arm
from .render import SceneRenderer
from .scene import BLOCKS, SUCCESS_RADIUS, Scene, sample_scene

RATE_HZ = 10.0
GAIN = 0.25
SPEED_FRACTION = 0.6
# Start poses: the tool anywhere on the table (uniform over this box, m), off every block, with
# the joints at least START_MIN_JOINT_TRAVEL (rad, the larger joint) from the goal, so every
# episode moves the arm (a start next to the goal would make the episode nearly constant, and an
# episode's own mean action, the replay metrics' baseline, nearly perfect).
START_BOX = ((-0.38, 0.05), (0.34, 0.68))  # (x0, y0), (x1, y1): within the table
START_MIN_JOINT_TRAVEL = 0.8
CAMERAS = ("top", "wrist")


@dataclass
class Observation:
    images: dict[str, np.ndarray]  # camera name → (224, 224, 3) uint8
    state: np.ndarray              # joint positions (rad), URDF order
    task: str


class PlanarArmSim:
    """The arm on a table with blocks. `reset(...)` starts an episode, `step(command)` advances
    one control period, `observe()` renders both cameras."""

    def __init__(self, arm: PlanarArm | None = None, rate_hz: float = RATE_HZ,
                 success_radius: float = SUCCESS_RADIUS):
        self.arm = arm or load_arm()
        self.rate_hz = float(rate_hz)
        self.success_radius = float(success_radius)
        self.scene: Scene | None = None
        self.q = np.zeros(self.arm.dof)
        self.steps = 0
        self._renderer: SceneRenderer | None = None

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def max_step(self) -> np.ndarray:
        """Largest joint motion in one control period (rad): the URDF velocity limits · dt."""
        return self.arm.velocity * self.dt

    def reset(self, seed: int | None = None, *, split: str = "train", scene: Scene | None = None,
              q0=None, blocks: tuple[int, int] = BLOCKS) -> Observation:
        rng = np.random.default_rng(seed)
        self.scene = scene if scene is not None else sample_scene(rng, split, blocks)
        if q0 is None:
            q0 = self._start_pose(rng)
        q0 = np.asarray(q0, np.float64)
        if not self.arm.within_limits(q0):
            raise ValueError(f"start pose {q0.tolist()} is outside the URDF limits "
                             f"[{self.arm.lower.tolist()}, {self.arm.upper.tolist()}]")
        self.q = q0.copy()
        self.steps = 0
        self._renderer = SceneRenderer(self.scene)
        return self.observe()

    def _start_pose(self, rng: np.random.Generator) -> np.ndarray:
        (x0, y0), (x1, y1) = START_BOX
        goal = self.goal_joints()
        for _ in range(1000):
            tool = rng.uniform((x0, y0), (x1, y1))
            q = self.arm.ik(tool)
            if q is None or np.max(np.abs(q - goal)) < START_MIN_JOINT_TRAVEL:
                continue
            if all(np.linalg.norm(tool - b.xy) > self.success_radius + 0.02 for b in self.scene.blocks):
                return q
        raise RuntimeError(f"no start pose found for scene {self.scene}")

    def step(self, command) -> Observation:
        """One control period towards the commanded joint positions (see the module doc)."""
        command = np.asarray(command, np.float64).reshape(-1)
        if command.shape != (self.arm.dof,):
            raise ValueError(f"command has {command.size} values, the arm has {self.arm.dof} joints "
                             f"({self.arm.joint_names})")
        if not np.all(np.isfinite(command)):
            raise ValueError(f"command {command.tolist()} holds NaN or infinite values")
        target = np.clip(command, self.arm.lower, self.arm.upper)
        move = np.clip(target - self.q, -self.max_step, self.max_step)
        self.q = np.clip(self.q + move, self.arm.lower, self.arm.upper)
        self.steps += 1
        return self.observe()

    def observe(self) -> Observation:
        if self.scene is None or self._renderer is None:
            raise RuntimeError("reset() the simulator before observing or stepping it")
        points = self.arm.points(self.q)
        tool = points[-1]
        images = {"top": self._renderer.top(points),
                  "wrist": self._renderer.wrist(tool, self.arm.tool_heading(self.q))}
        return Observation(images=images, state=self.q.copy(), task=self.scene.instruction)

    @property
    def tool_xy(self) -> np.ndarray:
        return self.arm.fk(self.q)

    def target_distance(self) -> float:
        """Distance (m) from the tool to the named block's centre."""
        if self.scene is None:
            raise RuntimeError("reset() the simulator first")
        return float(np.linalg.norm(self.tool_xy - np.asarray(self.scene.target_block.xy)))

    @property
    def success(self) -> bool:
        return self.target_distance() <= self.success_radius

    # ------------------------------------------------------------------------------ the expert

    def goal_joints(self) -> np.ndarray:
        """IK of the named block's centre (every place is reachable within the limits)."""
        if self.scene is None:
            raise RuntimeError("reset() the simulator first")
        goal = self.arm.ik(self.scene.target_block.xy)
        if goal is None:
            raise ValueError(f"block {self.scene.target_block} is out of the arm's reach")
        return goal

    def expert_command(self) -> np.ndarray:
        """The scripted expert's commanded joint positions for the current state."""
        step = np.clip(GAIN * (self.goal_joints() - self.q), -SPEED_FRACTION * self.max_step,
                       SPEED_FRACTION * self.max_step)
        return self.q + step

    def expert_chunk(self, horizon: int = 50) -> np.ndarray:
        """The expert's next `horizon` commands from the current state, (horizon, dof): what a
        perfect policy would predict (the simulator tracks commands within the limits exactly)."""
        goal, q, out = self.goal_joints(), self.q.copy(), []
        limit = SPEED_FRACTION * self.max_step
        for _ in range(horizon):
            q = q + np.clip(GAIN * (goal - q), -limit, limit)
            out.append(q)
        return np.stack(out)
