"""The planar arm as its URDF describes it: the kinematic chain (joint offsets in the table plane),
joint position and velocity limits, forward kinematics and the closed-form inverse kinematics.

Everything the simulator knows about the robot comes from `assets/planar_arm.urdf` through
`load_arm`, parsed with `xml.etree`: the chain is walked from the root link (the one no joint has
as its child) to the tip, so the file and the simulator can never disagree. The chain must be
planar: every joint turns about ±z and no origin rolls or pitches; anything else is refused with
the joint's name.

Frames: x to the right of the table, y away from the robot (forward), z up; angles
counter-clockwise from +x, in radians.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

URDF_PATH = Path(__file__).resolve().parent / "assets" / "planar_arm.urdf"


@dataclass(frozen=True)
class PlanarJoint:
    """One joint of the chain. `origin_xy`/`origin_yaw`: the joint frame in its parent frame (the
    URDF `<origin>`, z dropped); `axis_sign`: +1 for axis +z, -1 for -z, 0 for a fixed joint."""
    name: str
    kind: str  # "revolute" | "fixed"
    origin_xy: tuple[float, float]
    origin_yaw: float
    axis_sign: float
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0


@dataclass(frozen=True)
class PlanarArm:
    """A planar serial chain: `joints` from the base to the tool frame (revolute and fixed)."""
    name: str
    joints: tuple[PlanarJoint, ...]
    source: str

    @property
    def actuated(self) -> tuple[PlanarJoint, ...]:
        return tuple(j for j in self.joints if j.kind == "revolute")

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.actuated]

    @property
    def dof(self) -> int:
        return len(self.actuated)

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.actuated])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.actuated])

    @property
    def velocity(self) -> np.ndarray:
        """Velocity limits (rad/s), per actuated joint."""
        return np.array([j.velocity for j in self.actuated])

    def link_lengths(self) -> list[float]:
        """Distance from each actuated joint to the next joint frame (or the tool)."""
        lengths, after = [], False
        for j in self.joints:
            if after:
                lengths.append(math.hypot(*j.origin_xy))
            after = j.kind == "revolute"
        if after:  # a chain ending in a revolute joint has a zero-length last link
            lengths.append(0.0)
        return lengths

    def frames(self, q) -> list[tuple[float, float, float]]:
        """(x, y, heading) of every joint frame after its rotation, then of the tool frame: a
        2-D walk of the chain, T = T · trans(origin) · rot(origin_yaw) · rot(axis_sign · q_i)."""
        q = np.asarray(q, np.float64)
        if q.shape != (self.dof,):
            raise ValueError(f"{self.name}: joint vector has shape {q.shape}, expected ({self.dof},) "
                             f"for {self.joint_names}")
        x = y = heading = 0.0
        out, i = [], 0
        for j in self.joints:
            dx, dy = j.origin_xy
            x, y = x + math.cos(heading) * dx - math.sin(heading) * dy, y + math.sin(heading) * dx + math.cos(heading) * dy
            heading += j.origin_yaw
            if j.kind == "revolute":
                heading += j.axis_sign * float(q[i])
                i += 1
            out.append((x, y, heading))
        return out

    def points(self, q) -> np.ndarray:
        """(n_joints + 1, 2): base joint, each later joint, tool: the polyline drawn as the arm."""
        return np.array([(x, y) for x, y, _ in self.frames(q)])

    def fk(self, q) -> np.ndarray:
        """Tool position (x, y) in the base frame."""
        x, y, _ = self.frames(q)[-1]
        return np.array([x, y])

    def tool_heading(self, q) -> float:
        """Heading of the last link (rad): the direction the wrist camera looks along."""
        return self.frames(q)[-1][2]

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        q = np.asarray(q, np.float64)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def ik(self, target_xy) -> np.ndarray | None:
        """Joint angles that put the tool on `target_xy`, within the position limits, or None.

        Closed form for two revolute joints with straight links (law of cosines): the elbow angle
        is ±acos(...); the URDF's one-sided elbow range keeps one of the two solutions."""
        revolute = [k for k, j in enumerate(self.joints) if j.kind == "revolute"]
        if len(revolute) != 2:
            raise ValueError(f"{self.name}: the closed-form IK is for 2 revolute joints, the chain has {len(revolute)}")
        for j in self.joints[revolute[0] + 1:]:
            if abs(j.origin_xy[1]) > 1e-12 or abs(j.origin_yaw) > 1e-12:
                raise ValueError(f"{self.name}: joint {j.name}: the closed-form IK needs straight links "
                                 f"(origin y = 0, yaw = 0), got {j.origin_xy}, yaw {j.origin_yaw}")
        base_x, base_y, base_heading = self._before(revolute[0])
        l1, l2 = self.link_lengths()
        s1, s2 = self.joints[revolute[0]].axis_sign, self.joints[revolute[1]].axis_sign
        dx, dy = float(target_xy[0]) - base_x, float(target_xy[1]) - base_y
        cos_elbow = (dx * dx + dy * dy - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        if not -1.0 <= cos_elbow <= 1.0:
            return None
        best = None
        for elbow in (math.acos(cos_elbow), -math.acos(cos_elbow)):
            shoulder = math.atan2(dy, dx) - math.atan2(l2 * math.sin(elbow), l1 + l2 * math.cos(elbow)) - base_heading
            shoulder = math.atan2(math.sin(shoulder), math.cos(shoulder))
            q = np.array([s1 * shoulder, s2 * elbow])
            if self.within_limits(q) and best is None:
                best = q
        return best

    def _before(self, index: int) -> tuple[float, float, float]:
        """Frame of joint `index` before its own rotation (only fixed joints may precede it)."""
        x = y = heading = 0.0
        for j in self.joints[:index + 1]:
            if j.kind == "revolute" and j is not self.joints[index]:
                raise ValueError(f"{self.name}: joint {j.name} precedes the first IK joint")
            dx, dy = j.origin_xy
            x, y = x + math.cos(heading) * dx - math.sin(heading) * dy, y + math.sin(heading) * dx + math.cos(heading) * dy
            heading += j.origin_yaw
        return x, y, heading


def _floats(text: str | None, n: int, what: str) -> list[float]:
    parts = (text or " ".join(["0"] * n)).split()
    if len(parts) != n:
        raise ValueError(f"{what}: expected {n} numbers, got {text!r}")
    return [float(p) for p in parts]


def _parse_joint(el: ET.Element, source: str) -> tuple[str, str, PlanarJoint]:
    name = el.get("name") or "?"
    what = f"{source}: joint {name}"
    kind = el.get("type")
    if kind not in ("revolute", "fixed"):
        raise ValueError(f"{what}: type {kind!r}; this planar arm has revolute and fixed joints only")
    parent, child = el.find("parent"), el.find("child")
    if parent is None or child is None:
        raise ValueError(f"{what}: needs <parent link=…> and <child link=…>")
    origin = el.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, f"{what} origin xyz")
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, f"{what} origin rpy")
    if abs(rpy[0]) > 1e-12 or abs(rpy[1]) > 1e-12:
        raise ValueError(f"{what}: origin rpy {rpy} rolls or pitches; the arm must stay in the table plane")
    fields = dict(name=name, kind=kind, origin_xy=(xyz[0], xyz[1]), origin_yaw=rpy[2], axis_sign=0.0)
    if kind == "revolute":
        axis = _floats(el.find("axis").get("xyz") if el.find("axis") is not None else "1 0 0", 3, f"{what} axis")
        if abs(axis[0]) > 1e-12 or abs(axis[1]) > 1e-12 or abs(abs(axis[2]) - 1.0) > 1e-9:
            raise ValueError(f"{what}: axis {axis} is not ±z; a planar arm turns about the table normal")
        limit = el.find("limit")
        if limit is None:
            raise ValueError(f"{what}: a revolute joint needs <limit lower upper velocity effort>")
        values = {}
        for key in ("lower", "upper", "velocity", "effort"):
            if limit.get(key) is None:
                raise ValueError(f"{what}: <limit> lacks {key}")
            values[key] = float(limit.get(key))
        if not values["lower"] < values["upper"] or values["velocity"] <= 0:
            raise ValueError(f"{what}: limits need lower < upper and velocity > 0, got {values}")
        fields.update(axis_sign=math.copysign(1.0, axis[2]), **values)
    return parent.get("link"), child.get("link"), PlanarJoint(**fields)


def load_arm(path: str | Path = URDF_PATH) -> PlanarArm:
    """Parses a planar serial chain from a URDF file: root link → … → the one leaf."""
    path = Path(path)
    root = ET.parse(path).getroot()
    source = path.name
    joints = [_parse_joint(el, source) for el in root.findall("joint")]
    links = [el.get("name") for el in root.findall("link")]
    children = {c for _, c, _ in joints}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ValueError(f"{source}: expected one root link, found {roots}")
    by_parent: dict[str, list[tuple[str, PlanarJoint]]] = {}
    for parent, child, joint in joints:
        by_parent.setdefault(parent, []).append((child, joint))
    chain, link = [], roots[0]
    while link in by_parent:
        if len(by_parent[link]) != 1:
            raise ValueError(f"{source}: link {link} has {len(by_parent[link])} child joints; a serial chain has one")
        link, joint = by_parent[link][0]
        chain.append(joint)
    if len(chain) != len(joints):
        raise ValueError(f"{source}: {len(joints) - len(chain)} joints are not on the chain from {roots[0]}")
    if not any(j.kind == "revolute" for j in chain):
        raise ValueError(f"{source}: the chain has no revolute joint")
    return PlanarArm(name=root.get("name") or path.stem, joints=tuple(chain), source=str(path))
