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
saturated proportional approach: full speed far from the goal, a smooth exponential settle near
it. Every chunk of its commands is therefore a function of (q, q*) alone, which a policy can learn
from the state and the images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm import PlanarArm, load_arm
from .render import SceneRenderer
from .scene import SUCCESS_RADIUS, Scene, sample_scene

RATE_HZ = 10.0
GAIN = 0.25
SPEED_FRACTION = 0.6
# Start poses: folded towards the robot, the tool below the near row of places.
HOME_LOW = np.array([1.30, 2.35])
HOME_HIGH = np.array([1.85, 2.70])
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
              q0=None) -> Observation:
        rng = np.random.default_rng(seed)
        self.scene = scene if scene is not None else sample_scene(rng, split)
        if q0 is None:
            # A start pose whose tool is off every block (the task is never solved at step 0).
            for _ in range(100):
                q0 = rng.uniform(HOME_LOW, HOME_HIGH)
                if all(np.linalg.norm(self.arm.fk(q0) - b.xy) > self.success_radius + 0.02 for b in self.scene.blocks):
                    break
        q0 = np.asarray(q0, np.float64)
        if not self.arm.within_limits(q0):
            raise ValueError(f"start pose {q0.tolist()} is outside the URDF limits "
                             f"[{self.arm.lower.tolist()}, {self.arm.upper.tolist()}]")
        self.q = q0.copy()
        self.steps = 0
        self._renderer = SceneRenderer(self.scene)
        return self.observe()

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
