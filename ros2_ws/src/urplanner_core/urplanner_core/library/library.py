"""A policy library: sub-policies, each stored with the workcell it was trained for.

A library is a folder with a manifest ``library.yaml`` and, per sub-policy ``NAME``, its
policy file ``NAME.pt`` and its training scene ``NAME.yaml`` (robot, base pose, safety
offset, obstacle boxes = the *occupancy* it was trained with, target region and
orientation range). The scene file is the truth; the manifest lists the entries and
repeats what they are for (scene hash, robot, target region, occupancy names) so a reader
need not load them::

    format: urplanner-policy-library
    version: 1
    entries:
      - {name: desk_region1, policy: desk_region1.pt, scene: desk_region1.yaml,
         robot: panda, scene_hash: ..., goal_margin: 0.05, target_region: {...},
         occupancy: [desk, region2_volume, region3_volume]}

**Applicability.** A sub-policy *applies* to a query (current scene, goal pose) when

1. the robot is the one it was trained for (:func:`~urplanner_core.scene.scene.
   robot_content`: kinematics, limits, segments, a_r, TCP);
2. the goal lies in its target space: the goal position, in the training scene's world
   frame (through the base frame, so base poses may differ), lies in the target region
   grown by ``goal_margin`` (the training calls' margin, 5 cm) on every side, and the
   rotation from the region's orientation to the goal's has roll, pitch and yaw
   (R = R_region Rz(y) Ry(p) Rx(r), the sampler's convention) within ``orientation_range``
   plus :data:`ORIENTATION_SLACK` each;
3. every obstacle of the current scene is covered by its occupancy
   (:mod:`urplanner_core.library.occupancy`: expanded boxes, base frame, one box each).

**Retrieval** picks, among the applicable entries, the one with the tightest occupancy:
the smallest summed volume of its expanded training boxes (the least unneeded margin,
Sec. VIII: a far larger training box makes longer paths), then the smallest target region
(the more specialised), then the name.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from urplanner_core.agents.policy import Policy, PolicyError, load_policy
from urplanner_core.library.occupancy import total_volume, uncovered
from urplanner_core.scene.scene import Scene, SceneError, load_scene, robot_content, save_scene

MANIFEST = "library.yaml"
LIBRARY_FORMAT = "urplanner-policy-library"
LIBRARY_VERSION = 1
#: Default growth (m) of a target region for applicability (CallConfig.goal_margin).
DEFAULT_GOAL_MARGIN = 0.05
#: Slack (rad) on each of roll, pitch and yaw beyond the region's orientation range (the
#: service's default orientation tolerance).
ORIENTATION_SLACK = 0.01
#: Slack (m) on the grown target region's faces.
POSITION_SLACK = 1e-6


class LibraryError(ValueError):
    """A library folder or manifest is missing, malformed, or inconsistent."""


def robot_hash(scene: Scene) -> str:
    """SHA-256 of what a policy depends on in the scene's robot."""
    payload = json.dumps(robot_content(scene.robot), sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def rotation_rpy(rot: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw ``(3,)`` of ``rot`` = Rz(y) Ry(p) Rx(r) (inverse of ``rpy_matrix``)."""
    pitch = -math.asin(float(np.clip(rot[2, 0], -1.0, 1.0)))
    roll = math.atan2(float(rot[2, 1]), float(rot[2, 2]))
    yaw = math.atan2(float(rot[1, 0]), float(rot[0, 0]))
    return np.array([roll, pitch, yaw])


@dataclass(frozen=True, eq=False)
class LibraryEntry:
    """One sub-policy and the workcell it was trained for.

    Attributes:
        name: the entry's name (also its file stems).
        scene: its training scene (occupancy = ``scene.obstacles``).
        policy: the loaded policy (checked against ``scene``).
        goal_margin: the target region grows by this for applicability (m).
        info: what the manifest records about its training (episodes, validation).
    """

    name: str
    scene: Scene
    policy: Policy
    goal_margin: float = DEFAULT_GOAL_MARGIN
    info: dict[str, object] | None = None

    @property
    def occupancy_volume(self) -> float:
        """Summed volume of the expanded training boxes (m³)."""
        return total_volume(self.scene.expanded_obstacles)

    @property
    def region_volume(self) -> float:
        """Volume of the grown target region (m³)."""
        return float(np.prod(self.scene.target_region.size + 2.0 * self.goal_margin))

    def goal_refusal(self, scene: Scene, base_T_goal: np.ndarray) -> str | None:
        """Why the goal (``base_T_goal`` in ``scene``'s base frame) is outside this entry's
        target space, or ``None`` when it is inside."""
        world_T_goal = self.scene.world_T_base @ np.asarray(base_T_goal, dtype=float)
        region = self.scene.target_region
        offset = np.abs(world_T_goal[:3, 3] - region.center)
        limit = region.size / 2.0 + self.goal_margin + POSITION_SLACK
        if np.any(offset > limit):
            axis = int(np.argmax(offset - limit))
            return (
                f"goal is {offset[axis] - limit[axis] + POSITION_SLACK:.3f} m outside the "
                f"target region (grown by {self.goal_margin:g} m) along {'xyz'[axis]}"
            )
        rpy = rotation_rpy(region.rotation.T @ world_T_goal[:3, :3])
        excess = np.abs(rpy) - (region.orientation_range + ORIENTATION_SLACK)
        if np.any(excess > 0.0):
            axis = int(np.argmax(excess))
            return (
                f"goal orientation is {excess[axis]:.3f} rad beyond the trained range in "
                f"{('roll', 'pitch', 'yaw')[axis]}"
            )
        return None

    def applicability(self, scene: Scene, base_T_goal: np.ndarray) -> Applicability:
        """Whether this entry applies to ``scene`` and the goal (module docstring)."""
        if robot_hash(scene) != robot_hash(self.scene):
            why = f"trained for robot '{self.scene.robot.name}' (other kinematics or a_r)"
            return Applicability(self, False, why)
        refusal = self.goal_refusal(scene, base_T_goal)
        if refusal is not None:
            return Applicability(self, False, refusal)
        outside = uncovered(scene.expanded_obstacles, self.scene.expanded_obstacles)
        if outside:
            names = ", ".join(f"'{n}'" for n in outside[:3]) + (" …" if len(outside) > 3 else "")
            why = f"obstacle {names} outside its occupancy"
            return Applicability(self, False, why)
        return Applicability(self, True, "")


@dataclass(frozen=True, eq=False)
class Applicability:
    """One entry judged for one query: ``applies``, else ``reason``."""

    entry: LibraryEntry
    applies: bool
    reason: str

    def line(self) -> str:
        """``NAME: applies`` or ``NAME: REASON``."""
        return f"{self.entry.name}: {'applies' if self.applies else self.reason}"


def retrieval_key(entry: LibraryEntry) -> tuple[float, float, str]:
    """Sort key of the retrieval rule: tightest occupancy, smallest region, name."""
    return (round(entry.occupancy_volume, 9), round(entry.region_volume, 9), entry.name)


class PolicyLibrary:
    """A library folder (module docstring). Entries are replaced as a whole tuple, so a
    reader sees the library before or after an :meth:`add`, never half of it."""

    def __init__(self, root: Path, entries: tuple[LibraryEntry, ...] = ()) -> None:
        self.root = Path(root)
        self._entries = tuple(entries)
        self._lock = threading.Lock()

    @property
    def entries(self) -> tuple[LibraryEntry, ...]:
        """The entries, in manifest order."""
        return self._entries

    def names(self) -> list[str]:
        """Entry names in manifest order."""
        return [e.name for e in self._entries]

    @classmethod
    def load(cls, root: str | os.PathLike[str], create: bool = False) -> PolicyLibrary:
        """Load ``root/library.yaml`` and every entry it lists (all or nothing:
        :class:`LibraryError` names the entry and what is wrong). ``create``: a missing
        folder or manifest is an empty library (written on the first :meth:`add`)."""
        root = Path(root)
        manifest = root / MANIFEST
        if not manifest.exists():
            if create:
                return cls(root)
            raise LibraryError(f"{root}: no {MANIFEST}: not a policy library")
        try:
            data = yaml.safe_load(manifest.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise LibraryError(f"{manifest}: unreadable manifest ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != LIBRARY_FORMAT:
            raise LibraryError(f"{manifest}: not a policy library manifest")
        if data.get("version") != LIBRARY_VERSION:
            raise LibraryError(f"{manifest}: version {data.get('version')} is not supported")
        items = data.get("entries") or []
        if not isinstance(items, list):
            raise LibraryError(f"{manifest}: 'entries' must be a list")
        entries = []
        seen: set[str] = set()
        for k, item in enumerate(items):
            entry = _load_entry(root, item, f"{manifest}: entries[{k}]")
            if entry.name in seen:
                raise LibraryError(f"{manifest}: entry '{entry.name}' listed twice")
            seen.add(entry.name)
            entries.append(entry)
        return cls(root, tuple(entries))

    def judge(self, scene: Scene, base_T_goal: np.ndarray) -> list[Applicability]:
        """Every entry judged for the query: the applicable ones first, in retrieval
        order, then the others in manifest order."""
        judged = [e.applicability(scene, base_T_goal) for e in self._entries]
        good = sorted((j for j in judged if j.applies), key=lambda j: retrieval_key(j.entry))
        return good + [j for j in judged if not j.applies]

    def retrieve(
        self, scene: Scene, base_T_goal: np.ndarray
    ) -> tuple[LibraryEntry | None, list[Applicability]]:
        """The entry retrieval picks (``None``: none applies) and every entry's verdict."""
        judged = self.judge(scene, base_T_goal)
        best = judged[0].entry if judged and judged[0].applies else None
        return best, judged

    def add(
        self,
        name: str,
        policy_file: str | os.PathLike[str],
        scene: Scene,
        goal_margin: float = DEFAULT_GOAL_MARGIN,
        info: dict[str, object] | None = None,
    ) -> LibraryEntry:
        """Add (or replace) entry ``name``: copies the policy and writes the scene into the
        folder, checks the policy against the scene, then rewrites the manifest
        atomically. On any error the library is unchanged."""
        if not name or "/" in name or name.startswith("."):
            raise LibraryError(f"entry name {name!r}: must be a plain file stem")
        with self._lock:
            self.root.mkdir(parents=True, exist_ok=True)
            policy_tmp = self.root / f".{name}.pt.tmp"
            scene_tmp = self.root / f".{name}.yaml.tmp"
            shutil.copyfile(policy_file, policy_tmp)
            try:
                save_scene(scene, scene_tmp)
                load_policy(policy_tmp, load_scene(scene_tmp))
            except (PolicyError, SceneError) as exc:
                policy_tmp.unlink(missing_ok=True)
                scene_tmp.unlink(missing_ok=True)
                raise LibraryError(f"entry '{name}': {exc}") from None
            os.replace(policy_tmp, self.root / f"{name}.pt")
            os.replace(scene_tmp, self.root / f"{name}.yaml")
            stored = load_scene(self.root / f"{name}.yaml")
            entry = LibraryEntry(
                name,
                stored,
                load_policy(self.root / f"{name}.pt", stored),
                float(goal_margin),
                dict(info or {}),
            )
            if name in self.names():
                entries = tuple(entry if e.name == name else e for e in self._entries)
            else:
                entries = (*self._entries, entry)
            self._write_manifest(entries)
            self._entries = entries
            return entry

    def _write_manifest(self, entries: tuple[LibraryEntry, ...]) -> None:
        data = {
            "format": LIBRARY_FORMAT,
            "version": LIBRARY_VERSION,
            "entries": [manifest_item(e) for e in entries],
        }
        target = self.root / MANIFEST
        tmp = target.with_name(MANIFEST + ".tmp")
        tmp.write_text(yaml.safe_dump(data, sort_keys=False))
        os.replace(tmp, target)


def manifest_item(entry: LibraryEntry) -> dict[str, object]:
    """The manifest's record of ``entry`` (plain YAML values)."""
    region = entry.scene.to_dict()["target_region"]
    item: dict[str, object] = {
        "name": entry.name,
        "policy": f"{entry.name}.pt",
        "scene": f"{entry.name}.yaml",
        "robot": entry.scene.robot.name,
        "scene_hash": entry.scene.content_hash,
        "goal_margin": entry.goal_margin,
        "target_region": region,
        "occupancy": list(entry.scene.obstacles.names),
    }
    if entry.info:
        item["info"] = json.loads(json.dumps(entry.info))
    return item


def _load_entry(root: Path, item: object, where: str) -> LibraryEntry:
    if not isinstance(item, dict):
        raise LibraryError(f"{where}: must be a mapping")
    for key in ("name", "policy", "scene"):
        if not isinstance(item.get(key), str) or not item[key]:
            raise LibraryError(f"{where}: '{key}' must be a non-empty string")
    name = item["name"]
    margin = item.get("goal_margin", DEFAULT_GOAL_MARGIN)
    if (
        isinstance(margin, bool)
        or not isinstance(margin, int | float)
        or not (math.isfinite(margin) and margin >= 0)
    ):
        raise LibraryError(f"{where} ({name}): goal_margin must be a number >= 0")
    try:
        scene = load_scene(root / item["scene"])
        policy = load_policy(root / item["policy"], scene)
    except (SceneError, PolicyError) as exc:
        raise LibraryError(f"{where} ({name}): {exc}") from None
    recorded = item.get("scene_hash")
    if recorded is not None and recorded != scene.content_hash:
        raise LibraryError(
            f"{where} ({name}): the manifest's scene_hash does not match {item['scene']}"
        )
    info = item.get("info")
    info = info if isinstance(info, dict) else None
    return LibraryEntry(name, scene, policy, float(margin), info)
