"""Scenes: the workcell (robot, base pose, obstacle boxes, target region, start state).

The YAML format is documented in ``models/scenes/README.md``. Loading is all-or-nothing:
a malformed file raises :class:`SceneError` naming the file and the key, and no partial
scene is returned. Files are read strictly (:mod:`urplanner_core.yaml_input`: UTF-8, no
duplicate keys), unknown keys are refused (with the nearest known one), and a loaded file
is also checked for sense (:func:`check_scene_semantics`: a start free of the expanded
obstacles and a target region with at least one goal the planner service accepts).
"""

from __future__ import annotations

import difflib
import hashlib
import json
import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml

from urplanner_core.geometry.boxes import Boxes, matrix_to_quat_xyzw, quat_xyzw_to_matrix
from urplanner_core.geometry.slab import segment_box_overlap
from urplanner_core.robot.model import (
    RobotModel,
    RobotModelError,
    load_robot,
    models_dir,
    robot_from_description,
)
from urplanner_core.yaml_input import YamlInputError, read_yaml

#: Default number of policy steps per episode / rollout.
DEFAULT_MAX_STEPS = 200
#: Largest ``max_steps`` a scene may ask for (as ``EnvConfig.max_steps``).
MAX_STEPS_LIMIT = 100_000

#: The keys of each mapping of the scene format (``models/scenes/README.md``).
SCENE_KEYS = (
    "name",
    "frame_id",
    "robot",
    "base_pose",
    "safety_offset",
    "obstacles",
    "target_region",
    "start_configuration",
    "tolerances",
    "max_steps",
    "max_joint_step",
)
POSE_KEYS = ("position", "orientation")
OBSTACLE_KEYS = ("name", "center", "size", "orientation")
REGION_KEYS = ("center", "size", "orientation", "orientation_range")
TOLERANCE_KEYS = ("position", "orientation")
#: Goals drawn from a target region (after its centre and corners) before
#: :func:`check_scene_semantics` decides that the service accepts none of it.
REGION_CHECK_SAMPLES = 256
#: The workspace bound of obstacles (:func:`obstacle_outside_workspace`; scene files and live
#: updates): every box extent at most this (m) ...
MAX_OBSTACLE_SIZE = 10.0
#: ... and every box centre at most this far (m) from the robot base.
MAX_OBSTACLE_DISTANCE = 10.0


class SceneError(ValueError):
    """A scene file is malformed; the message names the file and the offending key."""


@dataclass(frozen=True)
class TargetRegion:
    """Box of goal positions with one goal orientation (world frame).

    Attributes:
        center: ``(3,)`` centre (m).
        size: ``(3,)`` full extents (m); zero extents are allowed (a plane or a point).
        orientation: ``(4,)`` goal orientation quaternion x y z w.
        orientation_range: ``(3,)`` half-range (rad) of roll/pitch/yaw perturbations
            applied to ``orientation`` when sampling goals (zeros = fixed orientation).
    """

    center: np.ndarray
    size: np.ndarray
    orientation: np.ndarray
    orientation_range: np.ndarray

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` uniform goals: positions ``(n, 3)`` and rotation matrices ``(n, 3, 3)``."""
        pos = self.center + (rng.random((n, 3)) - 0.5) * self.size
        rpy = (rng.random((n, 3)) * 2.0 - 1.0) * self.orientation_range
        return pos, self.rotation @ rpy_matrix(rpy)

    @cached_property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` goal orientation (computed once, read-only: every request reads it)."""
        rot = quat_xyzw_to_matrix(self.orientation)
        rot.setflags(write=False)
        return rot

    def sub_area_centres(self, per_axis: int = 5) -> np.ndarray:
        """Centres of the ``per_axis²`` sub-areas tiling the region's x–y extent at its centre
        height: ``(per_axis², 3)`` (25 for the default, as in Sec. VII)."""
        ticks = (np.arange(per_axis) + 0.5) / per_axis - 0.5
        gx, gy = np.meshgrid(ticks * self.size[0], ticks * self.size[1], indexing="ij")
        offsets = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=-1)
        return self.center + offsets


@dataclass(frozen=True, eq=False)
class Scene:
    """An immutable workcell. Obstacles are real (unexpanded) boxes in the world frame.

    Equality and hashing are by identity (the fields hold arrays); compare
    :attr:`content_hash` to know whether two scenes describe the same workcell. The fields
    are the whole scene: a changed copy (:meth:`with_robot`, :meth:`with_safety_offset`,
    :func:`scene_with_obstacles`) is rebuilt from :meth:`to_dict` by :func:`scene_from_dict`,
    validated as a loaded scene is, and keeps the robot model unless it replaces it.

    Attributes:
        name: scene name.
        source: file it was loaded from (``None`` if built in memory).
        frame_id: the world frame (the planning frame of goals).
        robot: the robot model.
        robot_ref: how the scene names the robot: a spec name or URDF path, or, for a
            robot built from URDF text, where the text came from (e.g.
            ``robot_description``; such a scene saved as YAML does not load again).
        world_T_base: ``(4, 4)`` robot base pose in the world frame.
        safety_offset: a_o (m).
        obstacles: real obstacle boxes, world frame.
        target_region: where goals are drawn.
        start_configuration: ``(dof,)`` start joint angles (rad).
        position_tolerance: success radius (m).
        orientation_tolerance: success angle between TCP and goal orientation (rad).
        max_steps: policy steps per episode.
        max_joint_step: bound on each joint increment per step (rad).
    """

    name: str
    source: Path | None
    frame_id: str
    robot: RobotModel
    robot_ref: str
    world_T_base: np.ndarray
    safety_offset: float
    obstacles: Boxes
    target_region: TargetRegion
    start_configuration: np.ndarray
    position_tolerance: float
    orientation_tolerance: float
    max_steps: int = DEFAULT_MAX_STEPS
    max_joint_step: float = 0.05

    @cached_property
    def base_T_world(self) -> np.ndarray:
        """``(4, 4)`` inverse of :attr:`world_T_base`."""
        return np.linalg.inv(self.world_T_base)

    @cached_property
    def expanded_obstacles(self) -> Boxes:
        """Obstacles in the robot base frame, expanded by a_r + a_o (Sec. III-A). With
        per-segment radii a_r is the largest (:attr:`RobotModel.max_radius`), and a segment
        tests these boxes shrunk by its :attr:`segment_pad`."""
        margin = self.robot.max_radius + self.safety_offset
        return self.obstacles.transformed(self.base_T_world).expanded(margin)

    @property
    def segment_pad(self) -> np.ndarray | None:
        """``(S,)`` per-segment change of :attr:`expanded_obstacles`' half extents (each
        segment's radius less the largest, <= 0), ``None`` for one radius: segment ``k``
        meets box ``g`` expanded by its own r_k + a_o."""
        return self.robot.radius_pad if self.robot.per_segment_radii else None

    @cached_property
    def goal_margin(self) -> float:
        """The expansion of the goal rule (:mod:`urplanner_core.scene.goals`): a_o plus the
        radius of the segments that end at the TCP (the largest of them; a_r with one
        radius or when none ends there)."""
        robot = self.robot
        if not robot.per_segment_radii:
            return robot.link_radius + self.safety_offset
        q = robot.clip(np.zeros(robot.dof))
        p_start, p_end, base_T_tcp = robot.segment_points(q)
        tcp = base_T_tcp[:3, 3] if base_T_tcp.ndim == 2 else base_T_tcp[0, :3, 3]
        at = (np.linalg.norm(p_start - tcp, axis=-1) < 1e-6) | (
            np.linalg.norm(p_end - tcp, axis=-1) < 1e-6
        )
        radius = float(robot.segment_radii[at].max()) if at.any() else robot.max_radius
        return radius + self.safety_offset

    @cached_property
    def goal_obstacles(self) -> Boxes:
        """Obstacles in the base frame expanded by :attr:`goal_margin` (the same boxes as
        :attr:`expanded_obstacles` for one radius)."""
        if not self.robot.per_segment_radii:
            return self.expanded_obstacles
        return self.obstacles.transformed(self.base_T_world).expanded(self.goal_margin)

    @cached_property
    def reachable_obstacles(self) -> Boxes:
        """:attr:`expanded_obstacles` that some segment can meet in some configuration:
        those within :meth:`~urplanner_core.robot.model.RobotModel.segment_reach` of joint
        1 (the rest can never overlap a segment, so collision tests may skip them; indices
        differ from :attr:`expanded_obstacles`)."""
        boxes = self.expanded_obstacles
        if boxes.count == 0:
            return boxes
        centre, radius = self.robot.segment_reach()
        p_box = np.einsum("gij,j->gi", boxes.box_T_world[:, :3, :3], centre)
        p_box += boxes.box_T_world[:, :3, 3]
        outside = np.linalg.norm(np.maximum(np.abs(p_box) - boxes.half_extents, 0.0), axis=1)
        keep = np.flatnonzero(outside <= radius + 1e-9)
        if len(keep) == boxes.count:
            return boxes
        return Boxes(
            tuple(boxes.names[k] for k in keep), boxes.world_T_box[keep], boxes.half_extents[keep]
        )

    def with_safety_offset(self, safety_offset: float) -> Scene:
        """A copy with another a_o (for the safety-offset sweep)."""
        if safety_offset < 0:
            raise SceneError(f"scene '{self.name}': safety_offset must be >= 0")
        return self._rebuilt({"safety_offset": float(safety_offset)})

    def with_robot(self, robot_ref: str, robot: RobotModel | None = None) -> Scene:
        """A copy with another robot: ``robot``, named ``robot_ref`` (see the attribute), or
        without ``robot`` the one ``robot_ref`` names (a spec name or URDF path, resolved
        as in a scene file). The start configuration must suit it (:class:`SceneError`)."""
        return self._rebuilt({"robot": robot_ref}, robot=robot)

    def _rebuilt(
        self,
        changes: Mapping[str, object],
        name: str | None = None,
        robot: RobotModel | None = None,
    ) -> Scene:
        """This scene with ``changes`` to its dict form, validated by :func:`scene_from_dict`;
        the robot is ``robot``, else this one unless ``changes`` names another."""
        if robot is None and "robot" not in changes:
            robot = self.robot
        data = {**self.to_dict(), **changes}
        return scene_from_dict(data, self.source, name=name or self.name, robot=robot)

    def goal_in_base(self, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """World-frame goal(s) → ``base_T_goal``: ``(..., 4, 4)``."""
        world_T_goal = np.zeros(np.shape(position)[:-1] + (4, 4))
        world_T_goal[..., :3, :3] = rotation
        world_T_goal[..., :3, 3] = position
        world_T_goal[..., 3, 3] = 1.0
        return self.base_T_world @ world_T_goal

    @cached_property
    def content_hash(self) -> str:
        """SHA-256 of everything a policy trained in this workcell depends on.

        Stored in policy files (and expert data, checkpoints) so a policy is not silently
        used in another workcell. It covers the robot as the policy sees it
        (:func:`robot_content`: kinematics, position limits, segments, a_r, TCP) and the
        scene: base pose, a_o, the obstacles (name, pose, extents, in order), the target
        region (centre, size, orientation, orientation range), the start configuration,
        the tolerances, ``max_steps`` and ``max_joint_step``. Left out, because no policy
        depends on them: the scene's name, source file (comments, key order) and world
        frame name, and how the scene names its robot (spec name or URDF path).
        """
        region = self.target_region
        payload = {
            "robot": robot_content(self.robot),
            "world_T_base": _rounded(self.world_T_base),
            "safety_offset": _rounded(self.safety_offset),
            "obstacles": [
                [n, _rounded(t), _rounded(h)]
                for n, t, h in zip(
                    self.obstacles.names,
                    self.obstacles.world_T_box,
                    self.obstacles.half_extents,
                    strict=True,
                )
            ],
            "target": {
                "center": _rounded(region.center),
                "size": _rounded(region.size),
                "orientation": _rounded(region.orientation),
                "orientation_range": _rounded(region.orientation_range),
            },
            "start_configuration": _rounded(self.start_configuration),
            "tolerances": [
                _rounded(self.position_tolerance),
                _rounded(self.orientation_tolerance),
            ],
            "max_steps": int(self.max_steps),
            "max_joint_step": _rounded(self.max_joint_step),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    def to_dict(self) -> dict[str, object]:
        """The scene in the YAML format (round-trips through :func:`scene_from_dict`)."""
        obstacles = []
        for name, world_T_box, half in zip(
            self.obstacles.names,
            self.obstacles.world_T_box,
            self.obstacles.half_extents,
            strict=True,
        ):
            obstacles.append(
                {
                    "name": name,
                    "center": world_T_box[:3, 3].tolist(),
                    "size": (2.0 * half).tolist(),
                    "orientation": matrix_to_quat_xyzw(world_T_box[:3, :3]).tolist(),
                }
            )
        region = self.target_region
        return {
            "name": self.name,
            "frame_id": self.frame_id,
            "robot": self.robot_ref,
            "base_pose": {
                "position": self.world_T_base[:3, 3].tolist(),
                "orientation": matrix_to_quat_xyzw(self.world_T_base[:3, :3]).tolist(),
            },
            "safety_offset": self.safety_offset,
            "obstacles": obstacles,
            "target_region": {
                "center": region.center.tolist(),
                "size": region.size.tolist(),
                "orientation": region.orientation.tolist(),
                "orientation_range": region.orientation_range.tolist(),
            },
            "start_configuration": self.start_configuration.tolist(),
            "tolerances": {
                "position": self.position_tolerance,
                "orientation": self.orientation_tolerance,
            },
            "max_steps": self.max_steps,
            "max_joint_step": self.max_joint_step,
        }


def _rounded(value: object) -> object:
    """``value`` as plain floats (lists for arrays) rounded to 1e-9, with -0.0 as 0.0: a
    hash input that float noise below a nanometre (or nanoradian) does not change."""
    return (np.round(np.asarray(value, dtype=float), 9) + 0.0).tolist()


def robot_content(robot: RobotModel) -> dict[str, object]:
    """What a policy depends on in ``robot``, as plain JSON data (part of
    :attr:`Scene.content_hash`).

    Name and joint names; position limits; the chain's joint placements
    ``parent_T_joint (dof, 4, 4)`` and axes ``(dof, 3)`` (the URDF kinematics); the segment
    end points in their joint frames (``segment_joint (2 S,)``, ``segment_local (2 S, 3)``:
    the segments as the collision model uses them, whatever frames the spec names); the TCP
    placement in its joint frame; a_r. Not velocity or acceleration limits (the timing
    after the policy uses them) nor collision meshes (the exact check's).
    """
    chain, tcp = robot.chain, robot.tcp_index
    return {
        "name": robot.name,
        "joints": list(robot.joint_names),
        "lower": _rounded(robot.lower),
        "upper": _rounded(robot.upper),
        "parent_T_joint": _rounded(chain.parent_T_joint),
        "axes": _rounded(chain.axes),
        "segment_joint": [int(j) for j in robot.segment_joint],
        "segment_local": _rounded(robot.segment_local),
        "tcp": [int(chain.frame_joint[tcp]), _rounded(chain.joint_T_frame[tcp])],
        "link_radius": _rounded(robot.link_radius),
        # Only with per-segment radii: one-radius robots keep the hashes they had.
        **({"segment_radii": _rounded(robot.segment_radii)} if robot.per_segment_radii else {}),
    }


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """``(..., 3)`` roll/pitch/yaw → ``(..., 3, 3)``: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


class _Reader:
    """Typed access to a YAML mapping that names the file and key on every error."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, key: str, why: str) -> SceneError:
        return SceneError(f"{self.source}: key '{key}': {why}")

    def known(self, data: object, path: str, keys: Collection[str]) -> None:
        """Refuse keys of mapping ``data`` (at ``path``) outside ``keys``, suggesting the
        nearest known key (a misspelled ``obstacle:`` would otherwise be ignored)."""
        if not isinstance(data, Mapping):
            return  # get() reports the type
        for key in data:
            if key in keys:
                continue
            full = f"{path}.{key}" if path else str(key)
            near = difflib.get_close_matches(str(key), list(keys), n=1)
            hint = f" (did you mean '{near[0]}'?)" if near else ""
            raise self.error(full, f"unknown key{hint}; known: {', '.join(keys)}")

    def get(self, data: Mapping[str, object], key: str, path: str) -> object:
        if not isinstance(data, Mapping):
            raise self.error(path, "must be a mapping")
        if key not in data:
            raise self.error(f"{path}.{key}" if path else key, "missing")
        return data[key]

    def number(
        self, value: object, key: str, *, positive: bool = False, nonneg: bool = False
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {type(value).__name__}")
        try:
            out = float(value)
        except OverflowError:
            digits = len(str(value))
            raise self.error(key, f"must be finite, got a {digits}-digit number") from None
        if not np.isfinite(out):
            raise self.error(key, "must be finite")
        if positive and out <= 0:
            raise self.error(key, f"must be > 0, got {out}")
        if nonneg and out < 0:
            raise self.error(key, f"must be >= 0, got {out}")
        return out

    def vector(self, value: object, key: str, n: int | None = None) -> np.ndarray:
        if not isinstance(value, (list, tuple)):
            raise self.error(key, f"must be a list of numbers, got {type(value).__name__}")
        if n is not None and len(value) != n:
            raise self.error(key, f"must have {n} numbers, got {len(value)}")
        return np.array([self.number(v, f"{key}[{i}]") for i, v in enumerate(value)])

    def quaternion(self, value: object, key: str) -> np.ndarray:
        quat = self.vector(value, key, 4)
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > 1e-3:
            raise self.error(key, f"quaternion (x y z w) must be unit length, norm is {norm:.6f}")
        return quat / norm


def _pose_matrix(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = quat_xyzw_to_matrix(quat)
    out[:3, 3] = position
    return out


def _resolve_robot(ref: str, source: Path | None, reader: _Reader) -> RobotModel:
    candidates = [ref]
    if source is not None and (ref.endswith(".urdf") or ref.endswith(".yaml")):
        candidates.insert(0, str((source.parent / ref).resolve()))
    errors: list[tuple[str, Exception]] = []
    for cand in candidates:
        try:
            return load_robot(cand)
        except RobotModelError as exc:
            errors.append((cand, exc))
    # The error of a file that exists (refused, malformed) says more than "not found".
    found = [exc for cand, exc in errors if cand != ref and os.path.lexists(cand)]
    raise reader.error("robot", str(found[0] if found else errors[-1][1]))


def scene_from_dict(
    data: Mapping[str, object],
    source: Path | None = None,
    name: str | None = None,
    robot: RobotModel | None = None,
) -> Scene:
    """Validate a parsed scene mapping and build a :class:`Scene` (see the module doc).

    With ``robot``, that model is the scene's robot and ``data["robot"]`` only names it
    (:attr:`Scene.robot_ref`); without, the robot ``data["robot"]`` names is loaded.
    """
    reader = _Reader(str(source) if source else "<scene>")
    if not isinstance(data, Mapping):
        raise SceneError(f"{reader.source}: a scene must be a YAML mapping")
    reader.known(data, "", SCENE_KEYS)
    frame_id = reader.get(data, "frame_id", "")
    if not isinstance(frame_id, str) or not frame_id:
        raise reader.error("frame_id", "must be a non-empty string")
    robot_ref = reader.get(data, "robot", "")
    if not isinstance(robot_ref, str):
        raise reader.error("robot", "must be a robot name or a URDF path")
    if robot is None:
        robot = _resolve_robot(robot_ref, source, reader)

    base = reader.get(data, "base_pose", "")
    reader.known(base, "base_pose", POSE_KEYS)
    base_pos = reader.vector(reader.get(base, "position", "base_pose"), "base_pose.position", 3)
    base_quat = reader.quaternion(
        reader.get(base, "orientation", "base_pose"), "base_pose.orientation"
    )
    safety = reader.number(reader.get(data, "safety_offset", ""), "safety_offset", nonneg=True)

    obstacles_raw = reader.get(data, "obstacles", "")
    if not isinstance(obstacles_raw, list):
        raise reader.error("obstacles", "must be a list of boxes")
    names, centers, sizes, quats = [], [], [], []
    first_index: dict[str, int] = {}
    for i, box in enumerate(obstacles_raw):
        key = f"obstacles[{i}]"
        box_name = reader.get(box, "name", key)
        reader.known(box, key, OBSTACLE_KEYS)
        if not isinstance(box_name, str) or not box_name:
            raise reader.error(f"{key}.name", "must be a non-empty string")
        if box_name in first_index:
            raise reader.error(
                f"{key}.name",
                f"duplicate obstacle name '{box_name}' (also obstacles[{first_index[box_name]}])",
            )
        first_index[box_name] = i
        centers.append(reader.vector(reader.get(box, "center", key), f"{key}.center", 3))
        size = reader.vector(reader.get(box, "size", key), f"{key}.size", 3)
        if np.any(size <= 0):
            raise reader.error(f"{key}.size", f"extents must be > 0, got {size.tolist()}")
        sizes.append(size)
        if "orientation" in box and box["orientation"] is not None:
            quats.append(reader.quaternion(box["orientation"], f"{key}.orientation"))
        else:
            quats.append(np.array([0.0, 0.0, 0.0, 1.0]))
        names.append(box_name)
    obstacles = (
        Boxes.from_center_size(names, np.array(centers), np.array(sizes), np.array(quats))
        if names
        else Boxes.empty()
    )

    region_raw = reader.get(data, "target_region", "")
    reader.known(region_raw, "target_region", REGION_KEYS)
    region_center = reader.vector(
        reader.get(region_raw, "center", "target_region"), "target_region.center", 3
    )
    region_size = reader.vector(
        reader.get(region_raw, "size", "target_region"), "target_region.size", 3
    )
    if np.any(region_size < 0):
        raise reader.error("target_region.size", "extents must be >= 0")
    region_quat = reader.quaternion(
        reader.get(region_raw, "orientation", "target_region"), "target_region.orientation"
    )
    o_range = region_raw.get("orientation_range", [0.0, 0.0, 0.0])
    region_range = reader.vector(o_range, "target_region.orientation_range", 3)
    if np.any(region_range < 0):
        raise reader.error("target_region.orientation_range", "half-ranges must be >= 0")
    region = TargetRegion(region_center, region_size, region_quat, region_range)

    start = reader.vector(
        reader.get(data, "start_configuration", ""), "start_configuration", robot.dof
    )
    if not robot.within_limits(start):
        bad = [
            f"{robot.joint_names[i]}={start[i]:.4f} not in [{robot.lower[i]:.4f}, "
            f"{robot.upper[i]:.4f}]"
            for i in range(robot.dof)
            if not robot.lower[i] <= start[i] <= robot.upper[i]
        ]
        raise reader.error("start_configuration", "outside joint limits: " + "; ".join(bad))

    tol = reader.get(data, "tolerances", "")
    reader.known(tol, "tolerances", TOLERANCE_KEYS)
    pos_tol = reader.number(
        reader.get(tol, "position", "tolerances"), "tolerances.position", positive=True
    )
    ori_tol = reader.number(
        reader.get(tol, "orientation", "tolerances"), "tolerances.orientation", positive=True
    )
    max_steps = data.get("max_steps", DEFAULT_MAX_STEPS)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps <= 0:
        raise reader.error("max_steps", "must be a positive integer")
    if max_steps > MAX_STEPS_LIMIT:
        raise reader.error("max_steps", f"must be <= {MAX_STEPS_LIMIT}, got {max_steps}")
    max_joint_step = reader.number(
        data.get("max_joint_step", 0.05), "max_joint_step", positive=True
    )
    if max_joint_step > np.pi:
        raise reader.error("max_joint_step", f"must be <= pi rad, got {max_joint_step}")
    scene_name = name or str(data.get("name") or (source.stem if source else "scene"))
    return Scene(
        name=scene_name,
        source=source,
        frame_id=frame_id,
        robot=robot,
        robot_ref=robot_ref,
        world_T_base=_pose_matrix(base_pos, base_quat),
        safety_offset=safety,
        obstacles=obstacles,
        target_region=region,
        start_configuration=start,
        position_tolerance=pos_tol,
        orientation_tolerance=ori_tol,
        max_steps=max_steps,
        max_joint_step=max_joint_step,
    )


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Load a scene YAML by path, or by name from ``models/scenes`` (``default``)."""
    source = Path(path)
    if not source.suffix and not source.exists():
        source = models_dir() / "scenes" / f"{source}.yaml"
    try:
        data = read_yaml(source, "scene")
    except YamlInputError as exc:
        raise SceneError(str(exc)) from None
    scene = scene_from_dict(data, source.resolve())
    check_scene_semantics(scene)
    return scene


#: :attr:`Scene.robot_ref` of a robot built from URDF text (a ``robot_description``).
ROBOT_DESCRIPTION_REF = "robot_description"


def scene_with_robot(scene: Scene, robot: str, robot_description: str) -> Scene:
    """The scene with its robot replaced by a spec name and/or by URDF text (which wins;
    see :func:`~urplanner_core.robot.model.robot_from_description`). Built from the text,
    no file: the exact check reads the same text. The same arguments give the same robot
    in every process (the planner's worker processes rebuild it so)."""
    if robot:
        scene = scene.with_robot(robot)
    if robot_description:
        model = robot_from_description(scene.robot, robot_description)
        scene = scene.with_robot(ROBOT_DESCRIPTION_REF, model)
    return scene


def obstacle_outside_workspace(
    scene: Scene, centres: np.ndarray, sizes: np.ndarray
) -> tuple[int, str] | None:
    """The first of ``G`` boxes (world ``centres (G, 3)``, full ``sizes (G, 3)``) outside the
    workspace bound, with why: an extent above :data:`MAX_OBSTACLE_SIZE`, or a centre more
    than :data:`MAX_OBSTACLE_DISTANCE` from ``scene``'s robot base; ``None`` if all are in."""
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    sizes = np.asarray(sizes, dtype=float).reshape(-1, 3)
    too_big = sizes.max(axis=1, initial=0.0) > MAX_OBSTACLE_SIZE
    distance = np.linalg.norm(centres - scene.world_T_base[:3, 3], axis=1)
    too_far = distance > MAX_OBSTACLE_DISTANCE
    bad = np.flatnonzero(too_big | too_far)
    if not bad.size:
        return None
    g = int(bad[0])
    if too_big[g]:
        return g, (
            f"size {sizes[g].tolist()} m is outside the workspace bound (every extent at most "
            f"{MAX_OBSTACLE_SIZE:g} m)"
        )
    return g, (
        f"centre {centres[g].tolist()} is {distance[g]:.3g} m from the robot base, outside "
        f"the workspace bound ({MAX_OBSTACLE_DISTANCE:g} m)"
    )


def start_collision(
    scene: Scene, q: np.ndarray, expanded: Boxes | None = None, offset: float | None = None
) -> str | None:
    """Why the robot at ``q`` overlaps one of the ``expanded`` boxes (base frame; default:
    the scene's obstacles expanded by a_r + a_o), naming the obstacle, the link segment and
    how far it runs inside; ``None`` when it is free. ``offset``: the a_o the boxes were
    expanded by besides the radius (for the message; default the scene's)."""
    robot = scene.robot
    expanded = scene.expanded_obstacles if expanded is None else expanded
    if not expanded.count:
        return None
    p_start, p_end, _ = robot.segment_points(np.asarray(q, dtype=float))
    overlap = segment_box_overlap(p_start, p_end, expanded, scene.segment_pad)  # (S, G)
    if not np.any(overlap > 0.0):
        return None
    seg, box = np.unravel_index(int(np.argmax(overlap)), overlap.shape)
    hits = int(np.count_nonzero(np.any(overlap > 0.0, axis=0)))
    a_o = scene.safety_offset if offset is None else offset
    margin = float(robot.segment_radii[seg]) + a_o
    what = "a_r + a_o" if a_o > 0 else "a_r (its capsule)"
    return (
        f"in collision: link segment {seg} runs {overlap[seg, box]:.3f} m inside obstacle "
        f"'{expanded.names[box]}' expanded by {what} = {margin:.3f} m"
        + (f" (and {hits - 1} more obstacles)" if hits > 1 else "")
    )


def _axis_inside(scene: Scene, q: np.ndarray) -> str | None:
    """Why the robot at ``q`` is certainly in collision: a link segment's axis (radius 0)
    runs inside a real obstacle; ``None`` otherwise."""
    real = scene.obstacles.transformed(scene.base_T_world)
    if not real.count:
        return None
    p_start, p_end, _ = scene.robot.segment_points(np.asarray(q, dtype=float))
    overlap = segment_box_overlap(p_start, p_end, real)
    if not np.any(overlap > 0.0):
        return None
    seg, box = np.unravel_index(int(np.argmax(overlap)), overlap.shape)
    return (
        f"link segment {seg}'s axis runs {overlap[seg, box]:.3f} m inside obstacle "
        f"'{real.names[box]}' itself"
    )


def capsule_boxes(scene: Scene) -> Boxes:
    """The real obstacles (base frame) expanded by the largest segment radius only (a_o = 0;
    a thinner segment meets them through its pad, as in the parameterized space): a
    configuration clear of them keeps its capsules, and so its meshes, out of the obstacles
    (a start within the safety margin that is clear of them escapes it:
    :mod:`urplanner_core.scene.escape`)."""
    return scene.obstacles.transformed(scene.base_T_world).expanded(scene.robot.max_radius)


def check_scene_semantics(scene: Scene, region: bool = True) -> None:
    """Raise :class:`SceneError` for a scene that parses but cannot be planned in.

    - an obstacle outside the workspace bound (:func:`obstacle_outside_workspace`: an
      extent above :data:`MAX_OBSTACLE_SIZE` or a centre farther than
      :data:`MAX_OBSTACLE_DISTANCE` from the robot base);
    - the start configuration is certainly in collision: a link segment's axis runs inside
      an obstacle (the message gives the obstacle, the segment and how far it runs inside
      the margin a_r + a_o, :func:`start_collision`). A start that is only within the
      margin loads; whether it is out of contact and can escape the margin is decided with
      the exact mesh check where it is planned from (:mod:`urplanner_core.scene.escape`);
    - the planner service accepts no goal of the target region (its centre, 8 corners and
      :data:`REGION_CHECK_SAMPLES` drawn goals are all beyond the arm's reach, inside an
      obstacle or within its safety margin; the message gives the distances). A region
      that merely touches or partly overlaps obstacles (a shelf) is accepted;
      ``urplanner scene check`` reports the accepted share. ``region=False`` checks the
      obstacles and the start only (the MoveIt import reports the region in more detail
      itself).

    Live obstacle updates (:mod:`urplanner_core.library.updates`) apply the same two
    functions to the boxes they touch.
    """
    where = str(scene.source) if scene.source else f"scene '{scene.name}'"
    robot, expanded = scene.robot, scene.goal_obstacles
    boxes = scene.obstacles
    centres, sizes = boxes.world_T_box[:, :3, 3], 2.0 * boxes.half_extents
    outside = obstacle_outside_workspace(scene, centres, sizes)
    if outside is not None:
        g, why = outside
        raise SceneError(f"{where}: key 'obstacles': obstacle '{boxes.names[g]}': {why}")
    problem = start_collision(scene, scene.start_configuration)
    inside = None if problem is None else _axis_inside(scene, scene.start_configuration)
    if inside is not None:
        raise SceneError(f"{where}: key 'start_configuration': {problem}, and {inside}")
    if not region:
        return
    target = scene.target_region
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    first = np.vstack([target.center[None], target.center + 0.5 * signs * target.size])
    drawn, _ = target.sample(np.random.default_rng(0), REGION_CHECK_SAMPLES)
    shoulder, reach = robot.reach()
    real = scene.obstacles.transformed(scene.base_T_world)
    spans, depth_real, depth_margin = [], [], []
    for chunk in (first, *np.array_split(drawn, max(1, REGION_CHECK_SAMPLES // 32))):
        p = chunk @ scene.base_T_world[:3, :3].T + scene.base_T_world[:3, 3]
        span = np.linalg.norm(p - shoulder, axis=1)
        d_real, d_margin = _inside_depth(real, p), _inside_depth(expanded, p)
        if np.any((span <= reach) & (d_real <= 0.0) & (d_margin <= 0.0)):
            return  # the service accepts a goal of the region
        spans.append(span)
        depth_real.append(d_real)
        depth_margin.append(d_margin)
    span, d_real = np.concatenate(spans), np.concatenate(depth_real)
    d_margin = np.concatenate(depth_margin)
    parts = []
    far = span > reach
    if far.any():
        parts.append(
            f"{np.count_nonzero(far)} beyond the arm's reach (nearest {span.min():.3f} m from "
            f"the shoulder, reach {reach:.3f} m)"
        )
    inside = ~far & (d_real > 0.0)
    if inside.any():
        names = _names_containing(real, scene, first)
        parts.append(
            f"{np.count_nonzero(inside)} inside an obstacle ({names}least depth "
            f"{d_real[inside].min():.3f} m)"
        )
    near = ~far & ~inside
    if near.any():
        margin = scene.goal_margin
        parts.append(
            f"{np.count_nonzero(near)} within the safety margin a_r + a_o = {margin:.3f} m of "
            f"an obstacle (least depth {d_margin[near].min():.3f} m)"
        )
    raise SceneError(
        f"{where}: key 'target_region': the planner service accepts no goal of it: of its "
        f"centre, 8 corners and {REGION_CHECK_SAMPLES} sampled goals, {'; '.join(parts)}"
    )


def _inside_depth(boxes: Boxes, p: np.ndarray) -> np.ndarray:
    """``(B,)`` how far (m) each point ``(B, 3)`` lies inside the box containing it most
    deeply (its distance to that box's nearest face); ``<= 0`` where none contains it."""
    if boxes.count == 0:
        return np.zeros(len(p))
    inv = boxes.box_T_world
    local = np.einsum("gij,bj->bgi", inv[:, :3, :3], p) + inv[None, :, :3, 3]
    depth = (boxes.half_extents[None] - np.abs(local)).min(axis=2)  # (B, G)
    return depth.max(axis=1)


def _names_containing(real: Boxes, scene: Scene, points: np.ndarray) -> str:
    """``"'box', 'shelf': "`` the real obstacles containing the region's centre or corners
    (world ``points``), or ``""``."""
    p = points @ scene.base_T_world[:3, :3].T + scene.base_T_world[:3, 3]
    inv = real.box_T_world
    local = np.einsum("gij,bj->bgi", inv[:, :3, :3], p) + inv[None, :, :3, 3]
    hit = np.all(np.abs(local) < real.half_extents[None], axis=2).any(axis=0)
    names = [f"'{real.names[i]}'" for i in np.flatnonzero(hit)[:5]]
    return f"{', '.join(names)}: " if names else ""


def available_scenes() -> list[str]:
    """Names of the scenes shipped under ``models/scenes``."""
    return sorted(p.stem for p in (models_dir() / "scenes").glob("*.yaml"))


def save_scene(scene: Scene, path: str | os.PathLike[str]) -> None:
    """Write ``scene`` as YAML atomically (a temp file renamed over the target)."""
    target = Path(path)
    tmp = target.with_suffix(target.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(scene.to_dict(), sort_keys=False))
    os.replace(tmp, target)


def scene_with_obstacles(scene: Scene, obstacles: Boxes, name: str | None = None) -> Scene:
    """A copy of ``scene`` with other obstacles (re-validated through the dict form)."""
    boxes = [
        {
            "name": n,
            "center": t[:3, 3].tolist(),
            "size": (2 * h).tolist(),
            "orientation": matrix_to_quat_xyzw(t[:3, :3]).tolist(),
        }
        for n, t, h in zip(
            obstacles.names, obstacles.world_T_box, obstacles.half_extents, strict=True
        )
    ]
    return scene._rebuilt({"obstacles": boxes}, name=name)
