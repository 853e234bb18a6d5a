"""``library build``: the sub-policies of a workcell described by several target regions.

A workcell file (YAML) names a base scene and its regions (the paper's Fig. 8.3 desk)::

    name: desk
    scene: desk.yaml              # robot, base pose, fixed obstacles, start, tolerances
    train: sub-policy             # a recipe (training/recipe.py), or urplanner train options
    regions:
      - name: region1
        volume: {center: [x, y, z], size: [sx, sy, sz]}   # its obstacle space
        target: {center: [...], size: [...], orientation: [x, y, z, w],
                 orientation_range: [r, p, y]}             # its goals
      - ...

Sub-policy ``NAME_REGION`` trains in the base scene with ``REGION``'s target and the
*other* regions' volumes as obstacles (named ``OTHER_volume``), on top of the scene's
fixed obstacles. The jobs run through :func:`urplanner_core.training.jobs.run_jobs`
(local processes, or Ray with an address); the manifest is written in region order once
every job is done, so a local and a Ray build of the same file give the same manifest.

Workcell and region names are plain names (:func:`~urplanner_core.library.library.
name_refusal`), checked when the file loads, before any job starts.

A job is named after its identity (:func:`~urplanner_core.training.jobs.job_identity`:
the training scene's content hash and the ``train`` options): its scene and run live in
``LIBRARY/build/NAME/ID/`` (``ID`` = the identity's first 16 hex digits). A rebuild of the
same file skips the finished jobs; a changed region volume, target or ``train`` option
gives the jobs it changes a new identity, so they train in fresh folders and the earlier
runs stay as they were (a rebuild with the old settings finds them done). When every job
is done, a manifest that does not load (torn, hand-edited) is moved aside to
``library.yaml.corrupt`` (``.corrupt.1``, … if taken) and rewritten from the finished jobs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from urplanner_core.errors import UserError
from urplanner_core.library.library import MANIFEST, LibraryError, PolicyLibrary, name_refusal
from urplanner_core.scene.scene import Scene, SceneError, load_scene, save_scene, scene_from_dict
from urplanner_core.training.cli import check_train_options
from urplanner_core.training.jobs import Progress, TrainJob, job_identity, run_jobs
from urplanner_core.training.recipe import PRESETS
from urplanner_core.yaml_input import YamlInputError, read_yaml

#: The library's sub-folder of the build's scenes and runs.
BUILD_DIR = "build"


@dataclass(frozen=True)
class Region:
    """One region of a workcell: its obstacle volume and its target region (YAML dicts)."""

    name: str
    volume: dict[str, object]
    target: dict[str, object]

    def __post_init__(self) -> None:
        refusal = name_refusal(self.name)
        if refusal is not None:
            raise LibraryError(f"region name {refusal}")


@dataclass(frozen=True)
class Workcell:
    """A workcell file: base scene, regions and the training options."""

    name: str
    scene: Scene
    regions: tuple[Region, ...]
    train: tuple[str, ...]

    def __post_init__(self) -> None:
        refusal = name_refusal(self.name)
        if refusal is not None:
            raise LibraryError(f"workcell name {refusal}")
        for region in self.regions:  # the sub-policy's name: NAME_REGION
            refusal = name_refusal(f"{self.name}_{region.name}")
            if refusal is not None:
                raise LibraryError(f"region '{region.name}': its sub-policy name {refusal}")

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
        data = read_yaml(source, "workcell file")
    except YamlInputError as exc:
        raise LibraryError(str(exc)) from None
    if not isinstance(data, Mapping):
        raise LibraryError(f"{source}: a workcell file is a mapping")
    name = data.get("name", source.stem)
    refusal = name_refusal(name)
    if refusal is not None:
        raise LibraryError(f"{source}: key 'name': {refusal}")
    scene_ref = data.get("scene")
    if not isinstance(scene_ref, str):
        raise LibraryError(f"{source}: key 'scene' must name the base scene YAML")
    scene_path = source.parent / scene_ref
    try:
        scene = load_scene(scene_path if scene_path.exists() else scene_ref)
    except SceneError as exc:
        raise LibraryError(f"{source}: key 'scene': {exc}") from None
    train = data.get("train", [])
    if isinstance(train, str) and train in PRESETS:
        train = list(PRESETS[train].args())
    if not isinstance(train, list) or not all(isinstance(a, str | int | float) for a in train):
        raise LibraryError(
            f"{source}: key 'train' must be a list of urplanner train options or one of "
            f"{', '.join(sorted(PRESETS))}"
        )
    try:  # refused now, not after the first job has trained
        check_train_options(train, f"{source}: key 'train'")
    except UserError as exc:
        raise LibraryError(str(exc)) from None
    items = data.get("regions")
    if not isinstance(items, list) or len(items) < 2:
        raise LibraryError(f"{source}: key 'regions' must list at least two regions")
    regions = []
    for k, item in enumerate(items):
        where = f"{source}: regions[{k}]"
        if not isinstance(item, Mapping) or not isinstance(item.get("name"), str):
            raise LibraryError(f"{where}: needs a 'name'")
        refusal = name_refusal(item["name"])
        if refusal is not None:
            raise LibraryError(f"{where}: 'name' {refusal}")
        for key in ("volume", "target"):
            if not isinstance(item.get(key), Mapping):
                raise LibraryError(f"{where} ({item['name']}): key '{key}' must be a mapping")
        regions.append(Region(item["name"], dict(item["volume"]), dict(item["target"])))
    if len({r.name for r in regions}) != len(regions):
        raise LibraryError(f"{source}: region names must be unique")
    try:
        cell = Workcell(name, scene, tuple(regions), tuple(str(a) for a in train))
    except LibraryError as exc:
        raise LibraryError(f"{source}: {exc}") from None
    for region in regions:  # every training scene must be valid before any training
        try:
            cell.cell(region)
        except SceneError as exc:
            raise LibraryError(f"{source}: region '{region.name}': {exc}") from None
    return cell


def build_jobs(workcell: Workcell, library_root: Path) -> list[tuple[TrainJob, Scene]]:
    """The training job and scene of each region: the scene written as
    ``LIBRARY/build/NAME/ID/scene.yaml``, the run in ``LIBRARY/build/NAME/ID/run`` (module
    docstring)."""
    out = []
    for region in workcell.regions:
        cell = workcell.cell(region)
        identity = job_identity(cell.content_hash, workcell.train)
        folder = Path(library_root) / BUILD_DIR / cell.name / identity[:16]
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
    note: Callable[[str], None] | None = None,
) -> PolicyLibrary:
    """Train (or resume) every region's sub-policy and write the library (module doc).
    ``note`` is told when a manifest that did not load was set aside and rewritten."""
    root = Path(library_root)
    jobs = build_jobs(workcell, root)
    results = run_jobs([j for j, _ in jobs], address, parallel, progress)
    try:
        library = PolicyLibrary.load(root, create=True)
    except LibraryError as exc:
        kept = _set_aside(root / MANIFEST)
        library = PolicyLibrary(root)
        if note is not None:
            note(
                f"{exc}: the manifest was moved to {kept} and is rewritten from the finished "
                "jobs (entries of other origin are listed there)"
            )
    for (job, scene), result in zip(jobs, results, strict=True):
        library.add(job.name, result.policy, scene, info={"workcell": workcell.name})
    return library


def _set_aside(manifest: Path) -> Path:
    """Rename ``manifest`` to the first free ``library.yaml.corrupt[.N]``; the new name."""
    target = manifest.with_name(manifest.name + ".corrupt")
    k = 0
    while target.exists():
        k += 1
        target = manifest.with_name(f"{manifest.name}.corrupt.{k}")
    os.replace(manifest, target)
    return target
