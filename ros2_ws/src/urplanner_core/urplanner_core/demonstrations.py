"""The demonstrations file: verified joint trajectories toward the target region, the
expert data of ED2 (:mod:`urplanner_core.diffusion.demos` makes them) and the experience of
the planner's ``demos`` stage (:mod:`urplanner_core.planning.stages.demos`).

File format (``.npz``, ``np.savez``, loads with ``allow_pickle=False``):

``trajectories`` float64 ``(n, N_D, dof)`` joint angles (rad), start first;
``goals`` float64 ``(n, 3)`` goal positions (world frame, m); ``goal_rotations`` float64
``(n, 3, 3)`` goal orientations (world frame); ``sub_area`` int64 ``(n,)`` index
``ix * per_axis + iy`` of the sub-area (as :meth:`TargetRegion.sub_area_centres` orders
them); and 0-d metadata arrays ``format`` ("urplanner-demos"), ``version`` (1),
``scene`` (name), ``scene_hash`` (``Scene.content_hash``), ``source`` ("rrtconnect" or
the policy file), ``k`` (demonstrations per sub-area), ``per_axis``, ``seed``, and
``joint_names`` (``(dof,)`` strings).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from urplanner_core.safe_io import ARRAY_LIMIT, InputFileError, open_bounded
from urplanner_core.scene.scene import Scene

DEMOS_FORMAT = "urplanner-demos"
#: The demonstrations ``urplanner fit`` installs beside a policy (``POLICIES/<policy>/``),
#: for the planner's ``demos`` stage.
DEMOS_FILE = "demos.npz"
DEMOS_VERSION = 1


@dataclass(frozen=True)
class Demonstrations:
    """``n`` demonstrations of one scene (see the module docstring for the file keys)."""

    trajectories: np.ndarray
    goals: np.ndarray
    goal_rotations: np.ndarray
    sub_area: np.ndarray
    source: str
    k: int
    per_axis: int
    seed: int
    scene_name: str
    scene_hash: str
    joint_names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.trajectories)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the ``.npz`` file (atomically); returns its path."""
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + ".tmp.npz")
        np.savez(
            tmp,
            format=np.array(DEMOS_FORMAT),
            version=np.array(DEMOS_VERSION),
            trajectories=np.asarray(self.trajectories, dtype=np.float64),
            goals=np.asarray(self.goals, dtype=np.float64),
            goal_rotations=np.asarray(self.goal_rotations, dtype=np.float64),
            sub_area=np.asarray(self.sub_area, dtype=np.int64),
            source=np.array(self.source),
            k=np.array(self.k),
            per_axis=np.array(self.per_axis),
            seed=np.array(self.seed),
            scene=np.array(self.scene_name),
            scene_hash=np.array(self.scene_hash),
            joint_names=np.array(self.joint_names),
        )
        os.replace(tmp, target)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str], scene: Scene | None = None) -> Demonstrations:
        """Read a demonstrations file; with ``scene``, check it was made for that scene."""
        source = Path(path)
        try:
            with (
                open_bounded(source, "demonstrations file", ARRAY_LIMIT) as handle,
                _npz(handle, source) as data,
            ):
                if str(data["format"]) != DEMOS_FORMAT:
                    raise ValueError(f"{source}: not a URPlanner demonstrations file")
                if int(data["version"]) != DEMOS_VERSION:
                    raise ValueError(f"{source}: demonstrations version {data['version']}")
                demos = cls(
                    trajectories=data["trajectories"],
                    goals=data["goals"],
                    goal_rotations=data["goal_rotations"],
                    sub_area=data["sub_area"],
                    source=str(data["source"]),
                    k=int(data["k"]),
                    per_axis=int(data["per_axis"]),
                    seed=int(data["seed"]),
                    scene_name=str(data["scene"]),
                    scene_hash=str(data["scene_hash"]),
                    joint_names=tuple(str(n) for n in data["joint_names"]),
                )
        except FileNotFoundError:
            raise ValueError(f"{source}: demonstrations file not found") from None
        except InputFileError as exc:
            raise ValueError(str(exc)) from None
        except KeyError as exc:
            raise ValueError(f"{source}: demonstrations file lacks {exc}") from None
        except ValueError:
            raise
        except Exception as exc:  # a truncated or foreign archive: zipfile, OSError, EOFError
            raise ValueError(f"{source}: not a readable demonstrations file ({exc})") from None
        if scene is not None and scene.content_hash != demos.scene_hash:
            raise ValueError(
                f"{source}: demonstrations are for scene '{demos.scene_name}', not '{scene.name}'"
            )
        if scene is not None:
            demos.check(scene.robot.joint_names, source)
        return demos

    def check(self, joint_names: Sequence[str], source: object = "demonstrations") -> None:
        """``ValueError`` naming ``source`` unless the arrays are consistent: ``(n, N, dof)``
        finite trajectories of ``joint_names``' robot, ``(n, 3)`` goals and ``(n, 3, 3)``
        goal rotations."""
        traj = np.asarray(self.trajectories)
        n, dof = len(traj), len(joint_names)
        problems = []
        if traj.ndim != 3 or traj.shape[2] != dof or traj.shape[1] < 1:
            problems.append(f"trajectories must be (n, N, {dof}), not {traj.shape}")
        elif not np.all(np.isfinite(traj)):
            problems.append("trajectories have NaN or inf entries")
        if np.shape(self.goals) != (n, 3) or not np.all(np.isfinite(self.goals)):
            problems.append(f"goals must be ({n}, 3) finite positions")
        if np.shape(self.goal_rotations) != (n, 3, 3):
            problems.append(f"goal_rotations must be ({n}, 3, 3)")
        if tuple(self.joint_names) != tuple(joint_names):
            problems.append(f"joint names {list(self.joint_names)} are not the robot's")
        if problems:
            raise ValueError(f"{source}: " + "; ".join(problems))


def _npz(handle: BinaryIO, source: Path) -> np.lib.npyio.NpzFile:
    """``np.load`` of an ``.npz`` archive, never of a pickle: anything else is a
    ``ValueError`` naming ``source``."""
    try:
        data = np.load(handle, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"{source}: not a readable demonstrations file ({exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{source}: not a readable demonstrations file (not an .npz archive)")
    return data
