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

An entry's name is a plain name (:func:`name_refusal`), its ``policy`` and ``scene`` are
files inside the library folder (relative paths that resolve inside it, symlinks
resolved: no absolute path, no ``../`` out of it), and ``scene_hash`` is required and must
match the scene file; anything else refuses the whole library with the entry and the
reason. Entries the background trainer added carry ``info: {auto: true, ...}``.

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
import re
import shutil
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from urplanner_core.agents.policy import Policy, PolicyError, load_policy
from urplanner_core.errors import UserError
from urplanner_core.library.occupancy import total_volume, uncovered
from urplanner_core.scene.scene import Scene, SceneError, load_scene, robot_content, save_scene
from urplanner_core.yaml_input import YamlInputError, read_yaml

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
#: Entry, workcell and region names: file stems that stay in their folder.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
#: Longest name (characters).
NAME_MAX = 100


class LibraryError(UserError, ValueError):
    """A library folder or manifest is missing, malformed, or inconsistent (a user error:
    the command line and the nodes report the message, without a traceback)."""


def name_refusal(name: object) -> str | None:
    """Why ``name`` cannot name an entry, a workcell or a region (``None``: it can): it
    must match :data:`NAME_PATTERN` (letters, digits, ``_``, ``.``, ``-``; not starting
    with ``.`` or ``-``) and be at most :data:`NAME_MAX` characters."""
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name) or len(name) > NAME_MAX:
        return (
            f"{name!r} is not a plain name (letters, digits, '_', '.' and '-', not starting "
            f"with '.' or '-', at most {NAME_MAX} characters)"
        )
    return None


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
        info: what the manifest records about its training (episodes, validation;
            ``auto: true`` for a sub-policy the background trainer added).
        policy_file, scene_file: its files, relative to the library folder (``""``:
            ``NAME.pt`` and ``NAME.yaml``).
    """

    name: str
    scene: Scene
    policy: Policy
    goal_margin: float = DEFAULT_GOAL_MARGIN
    info: dict[str, object] | None = None
    policy_file: str = ""
    scene_file: str = ""

    @property
    def files(self) -> tuple[str, str]:
        """Its policy and scene file, relative to the library folder."""
        return (self.policy_file or f"{self.name}.pt", self.scene_file or f"{self.name}.yaml")

    @property
    def auto(self) -> bool:
        """Whether the background trainer added it (``info: {auto: true}``)."""
        return bool(self.info) and self.info.get("auto") is True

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
        folder or manifest is an empty library (written on the first :meth:`add`). A
        file is refused: a library is the folder that holds ``library.yaml``."""
        root = Path(root)
        manifest = root / MANIFEST
        if root.exists() and not root.is_dir():
            raise LibraryError(
                f"{root}: is a file, not a policy library folder (name the folder that holds "
                f"{MANIFEST})"
            )
        if not manifest.exists():
            if create:
                return cls(root)
            raise LibraryError(f"{root}: no {MANIFEST}: not a policy library")
        try:
            data = read_yaml(manifest, "library manifest")
        except YamlInputError as exc:
            raise LibraryError(str(exc)) from None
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
        evict: Sequence[str] = (),
    ) -> LibraryEntry:
        """Add (or replace) entry ``name``: copies the policy and writes the scene into the
        folder, checks the policy against the scene, then rewrites the manifest
        atomically. ``evict``: entries the same manifest write removes (their files are
        deleted after it). On any error the library is unchanged."""
        refusal = name_refusal(name)
        if refusal is not None:
            raise LibraryError(f"entry name {refusal}")
        evict = tuple(evict)
        with self._lock:
            unknown = [n for n in evict if n not in self.names() or n == name]
            if unknown:
                raise LibraryError(
                    f"entry '{name}': cannot evict {', '.join(map(repr, unknown))} (not another "
                    "entry of the library)"
                )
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
            gone = [e for e in self._entries if e.name in evict]
            kept = tuple(e for e in self._entries if e.name not in evict)
            if name in self.names():
                entries = tuple(entry if e.name == name else e for e in kept)
            else:
                entries = (*kept, entry)
            self._write_manifest(entries)
            self._entries = entries
            for old in gone:
                for ref in old.files:
                    if ref not in entry.files:
                        (self.root / ref).unlink(missing_ok=True)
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
        "policy": entry.files[0],
        "scene": entry.files[1],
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
    refusal = name_refusal(name)
    if refusal is not None:
        raise LibraryError(f"{where}: 'name' {refusal}")
    recorded = item.get("scene_hash")
    if not isinstance(recorded, str) or not recorded:
        raise LibraryError(
            f"{where} ({name}): 'scene_hash' is required (the content hash of its scene, "
            "which the library checks the scene file against)"
        )
    scene_path = _inside(root, item["scene"], "scene", f"{where} ({name})")
    policy_path = _inside(root, item["policy"], "policy", f"{where} ({name})")
    margin = item.get("goal_margin", DEFAULT_GOAL_MARGIN)
    if (
        isinstance(margin, bool)
        or not isinstance(margin, int | float)
        or not (math.isfinite(margin) and margin >= 0)
    ):
        raise LibraryError(f"{where} ({name}): goal_margin must be a number >= 0")
    try:
        scene = load_scene(scene_path)
        policy = load_policy(policy_path, scene)
    except (SceneError, PolicyError) as exc:
        raise LibraryError(f"{where} ({name}): {exc}") from None
    if recorded != scene.content_hash:
        raise LibraryError(
            f"{where} ({name}): the manifest's scene_hash does not match {item['scene']}"
        )
    info = item.get("info")
    info = info if isinstance(info, dict) else None
    return LibraryEntry(name, scene, policy, float(margin), info, item["policy"], item["scene"])


def _inside(root: Path, ref: str, key: str, where: str) -> Path:
    """The file ``ref`` of an entry (``key``: policy or scene), which must be relative to
    the library folder and resolve inside it, symlinks resolved (:class:`LibraryError`)."""
    if Path(ref).is_absolute():
        raise LibraryError(
            f"{where}: '{key}' {ref} is an absolute path: an entry's files are named "
            "relative to the library folder, inside it"
        )
    base = root.resolve()
    path = (base / ref).resolve()
    if not path.is_relative_to(base):
        raise LibraryError(
            f"{where}: '{key}' {ref} resolves to {path}, outside the library folder {base}"
        )
    if not path.is_file():
        raise LibraryError(f"{where}: '{key}' {ref}: no such file in the library folder")
    return path
