"""``library build``: the sub-policies of a workcell described by several target regions.

A workcell file (YAML) names a base scene and its regions (the paper's Fig. 8.3 desk)::

    name: desk
    scene: desk.yaml              # robot, base pose, fixed obstacles, start, tolerances
    train: [--critics, 1, --zeta, 5, --episodes, 300, --eval-every, 50, --eval-goals, 15]
    regions:
      - name: region1
        volume: {center: [x, y, z], size: [sx, sy, sz]}   # its obstacle space
        target: {center: [...], size: [...], orientation: [x, y, z, w],
                 orientation_range: [r, p, y]}             # its goals
      - ...

Sub-policy ``NAME_REGION`` trains in the base scene with ``REGION``'s target and the
*other* regions' volumes as obstacles (named ``OTHER_volume``), on top of the scene's
fixed obstacles. The jobs run through :func:`urplanner_core.training.jobs.run_jobs`
(local processes, or Ray with an address); finished ones are not retrained; the manifest
is written in region order once every job is done, so a local and a Ray build of the same
file give the same manifest.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.scene.scene import Scene, SceneError, load_scene, save_scene, scene_from_dict
from urplanner_core.training.jobs import Progress, TrainJob, run_jobs


@dataclass(frozen=True)
class Region:
    """One region of a workcell: its obstacle volume and its target region (YAML dicts)."""

    name: str
    volume: dict[str, object]
    target: dict[str, object]


@dataclass(frozen=True)
class Workcell:
    """A workcell file: base scene, regions and the training options."""

    name: str
    scene: Scene
    regions: tuple[Region, ...]
    train: tuple[str, ...]

    def cell(self, region: Region) -> Scene:
        """The training scene of ``region``'s sub-policy (module docstring)."""
        data = self.scene.to_dict()
        obstacles = list(data["obstacles"])
        for other in self.regions:
            if other.name != region.name:
                obstacles.append({"name": f"{other.name}_volume", **other.volume})
        data.update(obstacles=obstacles, target_region=dict(region.target))
        name = f"{self.name}_{region.name}"
        data["name"] = name
        return scene_from_dict(data, self.scene.source, name=name, robot=self.scene.robot)


def load_workcell(path: str | os.PathLike[str]) -> Workcell:
    """Load and validate a workcell file (:class:`LibraryError` names the key)."""
    source = Path(path)
    try:
        data = yaml.safe_load(source.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise LibraryError(f"{source}: unreadable workcell file ({exc})") from None
    if not isinstance(data, Mapping):
        raise LibraryError(f"{source}: a workcell file is a mapping")
    name = data.get("name", source.stem)
    if not isinstance(name, str) or not name or "/" in name:
        raise LibraryError(f"{source}: key 'name' must be a plain name")
    scene_ref = data.get("scene")
    if not isinstance(scene_ref, str):
        raise LibraryError(f"{source}: key 'scene' must name the base scene YAML")
    scene_path = source.parent / scene_ref
    try:
        scene = load_scene(scene_path if scene_path.exists() else scene_ref)
    except SceneError as exc:
        raise LibraryError(f"{source}: key 'scene': {exc}") from None
    train = data.get("train", [])
    if not isinstance(train, list) or not all(isinstance(a, str | int | float) for a in train):
        raise LibraryError(f"{source}: key 'train' must be a list of urplanner train options")
    items = data.get("regions")
    if not isinstance(items, list) or len(items) < 2:
        raise LibraryError(f"{source}: key 'regions' must list at least two regions")
    regions = []
    for k, item in enumerate(items):
        where = f"{source}: regions[{k}]"
        if not isinstance(item, Mapping) or not isinstance(item.get("name"), str):
            raise LibraryError(f"{where}: needs a 'name'")
        for key in ("volume", "target"):
            if not isinstance(item.get(key), Mapping):
                raise LibraryError(f"{where} ({item['name']}): key '{key}' must be a mapping")
        regions.append(Region(item["name"], dict(item["volume"]), dict(item["target"])))
    if len({r.name for r in regions}) != len(regions):
        raise LibraryError(f"{source}: region names must be unique")
    cell = Workcell(name, scene, tuple(regions), tuple(str(a) for a in train))
    for region in regions:  # every training scene must be valid before any training
        try:
            cell.cell(region)
        except SceneError as exc:
            raise LibraryError(f"{source}: region '{region.name}': {exc}") from None
    return cell


def build_jobs(workcell: Workcell, library_root: Path) -> list[tuple[TrainJob, Scene]]:
    """The training job and scene of each region (scenes written under
    ``LIBRARY/build/NAME/scene.yaml``, runs in ``LIBRARY/build/NAME/run``)."""
    out = []
    for region in workcell.regions:
        cell = workcell.cell(region)
        folder = Path(library_root) / "build" / cell.name
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "scene.yaml"
        save_scene(cell, path)
        out.append((TrainJob(cell.name, path, folder / "run", workcell.train), load_scene(path)))
    return out


def build_library(
    workcell: Workcell,
    library_root: str | os.PathLike[str],
    address: str | None = None,
    parallel: int = 1,
    progress: Progress | None = None,
) -> PolicyLibrary:
    """Train (or resume) every region's sub-policy and write the library (module doc)."""
    root = Path(library_root)
    jobs = build_jobs(workcell, root)
    results = run_jobs([j for j, _ in jobs], address, parallel, progress)
    library = PolicyLibrary.load(root, create=True)
    for (job, scene), result in zip(jobs, results, strict=True):
        library.add(job.name, result.policy, scene, info={"workcell": workcell.name})
    return library
