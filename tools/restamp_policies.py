"""One-off: restamp shipped policy files from the old ``Scene.content_hash`` to the new one.

The content hash once left out the robot's kinematics, limits, segments and a_r, the
target region's orientation range, the start configuration, the tolerances and the step
limits. It now covers them, so every scene's hash changed and every policy file's stored
``scene_hash`` stopped matching. For each policy file this script recomputes its scene's
hash both ways, the old way (:func:`old_content_hash`, kept here verbatim) and with the
installed ``urplanner_core`` (the new way):

* stored == new hash: already current, left alone;
* stored == old hash: the policy was trained in a scene that is the same for everything
  the old hash saw; ``scene_hash`` is rewritten to the new hash, nothing else changes
  (written to a temporary file in the same folder, then renamed over the original);
* neither: refused (the scene changed in something the old hash saw too), left alone,
  and the exit status is 1.

A match of the old hash cannot tell whether the scene changed in what only the new hash
sees (e.g. a new ``orientation_range``): restamp only the files whose scenes you know are
the ones they were trained in, by naming them.

Usage (from the repository root, with the new ``urplanner_core`` importable)::

    python tools/restamp_policies.py [--models DIR] [--dry-run] [POLICY.pt ...]

Without POLICY arguments every ``DIR/policies/*.pt`` is processed (``DIR`` defaults to
this repository's ``models/``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from urplanner_core.scene.scene import Scene

REPO = Path(__file__).resolve().parents[1]


def old_content_hash(scene: Scene) -> str:
    """``Scene.content_hash`` as it was before it covered the policy's whole workcell."""
    payload = {
        "robot": scene.robot.name,
        "joints": list(scene.robot.joint_names),
        "world_T_base": np.round(scene.world_T_base, 9).tolist(),
        "safety_offset": round(scene.safety_offset, 9),
        "obstacles": [
            [n, np.round(t, 9).tolist(), np.round(h, 9).tolist()]
            for n, t, h in zip(
                scene.obstacles.names,
                scene.obstacles.world_T_box,
                scene.obstacles.half_extents,
                strict=True,
            )
        ],
        "target": [
            np.round(scene.target_region.center, 9).tolist(),
            np.round(scene.target_region.size, 9).tolist(),
            np.round(scene.target_region.orientation, 9).tolist(),
        ],
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def restamp(path: Path, models: Path, dry_run: bool) -> tuple[str, str]:
    """Process one policy file; returns (outcome, detail), outcome one of ``current``,
    ``restamped``, ``refused``."""
    from urplanner_core.scene.scene import SceneError, load_scene

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for unreadable archives
        return "refused", f"not a readable policy file ({exc})"
    if not isinstance(data, dict) or data.get("format") != "urplanner-policy":
        return "refused", "not a URPlanner policy file"
    scene_name = str(data.get("scene", ""))
    scene_file = models / "scenes" / f"{scene_name}.yaml"
    try:
        scene = load_scene(scene_file)
    except SceneError as exc:
        return "refused", f"its scene '{scene_name}' does not load: {exc}"
    stored, old, new = str(data.get("scene_hash", "")), old_content_hash(scene), scene.content_hash
    label = f"scene {scene_name}: stored {stored[:12]}, old {old[:12]}, new {new[:12]}"
    if stored == new:
        return "current", label
    if stored != old:
        return "refused", f"{label}: the stored hash is neither the old nor the new one"
    if not dry_run:
        data["scene_hash"] = new
        tmp = path.with_name(f".{path.name}.restamp.tmp")
        try:
            torch.save(data, tmp)
            check = torch.load(tmp, map_location="cpu", weights_only=True)
            if check["scene_hash"] != new:
                raise RuntimeError("the rewritten file does not read back")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return "restamped", label


def main(argv: list[str] | None = None) -> int:
    """Restamp the given (or all shipped) policy files; 1 if any was refused."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policies", nargs="*", type=Path, help="policy files (default: all)")
    parser.add_argument("--models", type=Path, default=REPO / "models", help="models/ folder")
    parser.add_argument("--dry-run", action="store_true", help="report only, write nothing")
    args = parser.parse_args(argv)
    models = args.models.resolve()
    # Scenes and the robots they name resolve in the same models/ folder.
    os.environ["URPLANNER_MODELS"] = str(models)
    import urplanner_core.scene.scene as scene_module

    if not hasattr(scene_module, "robot_content"):
        print(
            f"restamp: {scene_module.__file__} still has the old content hash: put the new "
            "urplanner_core first on PYTHONPATH",
            file=sys.stderr,
        )
        return 2
    paths = args.policies or sorted((models / "policies").glob("*.pt"))
    refused = 0
    for path in paths:
        outcome, detail = restamp(path, models, args.dry_run)
        refused += outcome == "refused"
        verb = "would restamp" if args.dry_run and outcome == "restamped" else outcome
        print(f"{path}: {verb} ({detail})")
    return 1 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
