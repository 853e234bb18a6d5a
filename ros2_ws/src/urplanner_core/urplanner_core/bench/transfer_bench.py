"""``urplanner bench transfer``: time to a stable policy from a base policy vs from scratch.

The paper's Sec. VIII cases, built from a base scene (``--scene``, whose policy is
``--base``):

- ``raised`` / ``lowered``: the target region moved up / down by ``--shift`` (10 cm);
- ``smaller``: every obstacle not named in ``--keep`` (the support surface) scaled by
  ``--shrink`` (0.8) about its centre;
- ``larger``: those obstacles stretched upwards by ``--stretch`` (1.3× their height, the
  bottom face kept).

For each case two runs train in the same command, one after the other, on the same
machine, through the job interface (:mod:`urplanner_core.training.jobs`): from scratch,
and ``--init-from BASE`` with ``--transfer-set`` overrides (default a 5× lower actor
learning rate, ``lr_actor=2e-4``: a base policy's actor is already good, and full-rate
updates from a critic that has not yet fitted the new cell undo it). Both use the README's
recipe and evaluate every ``--eval-every`` episodes through the service pipeline. *Time to
stable* is the training time (the run's ``wall_time``, evaluation excluded) at the first
evaluation that reaches ``--stable`` validation success and is not followed by one below
it; the table gives it with the episodes and the last validation success.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.scene.scene import Scene, load_scene, save_scene, scene_from_dict
from urplanner_core.training.jobs import TrainJob, run_jobs

CASES = ("raised", "lowered", "smaller", "larger")


def case_scene(
    base: Scene,
    case: str,
    shift: float = 0.10,
    shrink: float = 0.8,
    stretch: float = 1.3,
    keep: tuple[str, ...] = ("table", "desk"),
) -> Scene:
    """The scene of one transfer ``case`` (module docstring)."""
    if case not in CASES:
        raise ValueError(f"unknown transfer case {case!r} (known: {', '.join(CASES)})")
    data = base.to_dict()
    if case in ("raised", "lowered"):
        region = dict(data["target_region"])
        centre = list(region["center"])
        centre[2] += shift if case == "raised" else -shift
        region["center"] = centre
        data["target_region"] = region
    else:
        boxes = []
        for box in data["obstacles"]:
            box = dict(box)
            if box["name"] not in keep:
                size = np.asarray(box["size"], dtype=float)
                centre = np.asarray(box["center"], dtype=float)
                if case == "smaller":
                    size = size * shrink
                else:
                    grown = size[2] * stretch
                    centre[2] += (grown - size[2]) / 2.0
                    size[2] = grown
                box.update(size=size.tolist(), center=centre.tolist())
            boxes.append(box)
        data["obstacles"] = boxes
    name = f"{base.name}_{case}"
    return scene_from_dict(data, base.source, name=name, robot=base.robot)


def time_to_stable(rows: list[dict[str, object]], threshold: float) -> dict[str, object]:
    """When a run's validation became stable (module docstring) from its metrics rows."""
    evals = [r for r in rows if "eval_success" in r]
    last = float(evals[-1]["eval_success"]) if evals else float("nan")
    for k, row in enumerate(evals):
        if all(float(r["eval_success"]) >= threshold for r in evals[k:]):
            return {
                "time_s": float(row["wall_time"]),
                "episode": int(row["episode"]),
                "last_success": last,
            }
    return {"time_s": None, "episode": None, "last_success": last}


def _rows(out: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench transfer``."""
    parser = sub.add_parser("transfer", help="time to a stable policy: transfer vs scratch")
    parser.add_argument("--scene", default="default", help="base scene")
    parser.add_argument("--base", default="models/policies/default.pt")
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--shift", type=float, default=0.10)
    parser.add_argument("--shrink", type=float, default=0.8)
    parser.add_argument("--stretch", type=float, default=1.3)
    parser.add_argument("--keep", default="table,desk", help="obstacles the cases leave as is")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--eval-every", type=int, default=25)
    parser.add_argument("--eval-goals", type=int, default=15)
    parser.add_argument("--stable", type=float, default=0.9, help="validation success")
    parser.add_argument(
        "--transfer-set",
        action="append",
        default=None,
        metavar="FIELD=VALUE",
        help="AgentConfig overrides of the transfer runs (default: lr_actor=2e-4)",
    )
    parser.add_argument("--work", type=Path, default=Path("out/bench_transfer"))
    parser.add_argument("--out", type=Path, help="Markdown file for the result section")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train each case from scratch and from the base, then print the table."""
    base = load_scene(args.scene)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    keep = tuple(k.strip() for k in args.keep.split(",") if k.strip())
    overrides = args.transfer_set if args.transfer_set is not None else ["lr_actor=2e-4"]
    recipe = [
        "--critics", "1", "--zeta", "5", "--episodes", str(args.episodes),
        "--eval-every", str(args.eval_every), "--eval-goals", str(args.eval_goals),
        "--threads", "1",
    ]  # fmt: skip
    transfer = ["--init-from", str(Path(args.base).resolve())]
    for item in overrides:
        transfer += ["--set", item]
    jobs = []
    for case in cases:
        scene = case_scene(base, case, args.shift, args.shrink, args.stretch, keep)
        folder = args.work / case
        folder.mkdir(parents=True, exist_ok=True)
        save_scene(scene, folder / "scene.yaml")
        jobs.append(
            TrainJob(f"{case}/scratch", folder / "scene.yaml", folder / "scratch", tuple(recipe))
        )
        jobs.append(
            TrainJob(
                f"{case}/transfer",
                folder / "scene.yaml",
                folder / "transfer",
                (*recipe, *transfer),
            )
        )

    def progress(job: TrainJob, done: int, total: int) -> None:
        if done == total or done % 50 == 0:
            print(f"  {job.name}: {done}/{total} episodes", flush=True)

    run_jobs(jobs, progress=progress)
    lines = [
        f"Base policy `{args.base}` (scene `{base.name}`); stable = validation success ≥ "
        f"{args.stable:g} at every evaluation from then on (every {args.eval_every} episodes, "
        f"{args.eval_goals} calls per class); transfer overrides: {', '.join(overrides)}.",
        "",
        "| case | from scratch: time to stable (episode) | transfer: time to stable (episode) "
        "| ratio | last validation scratch / transfer |",
        "|---|---|---|---|---|",
    ]
    for case in cases:
        scratch = time_to_stable(_rows(args.work / case / "scratch"), args.stable)
        moved = time_to_stable(_rows(args.work / case / "transfer"), args.stable)

        def cell(r: dict[str, object]) -> str:
            if r["time_s"] is None:
                return f"not stable in {args.episodes} episodes"
            return f"{r['time_s']:.0f} s ({r['episode']})"

        ratio = "–"
        if scratch["time_s"] and moved["time_s"] is not None:
            ratio = f"{moved['time_s'] / scratch['time_s']:.2f}"
        lines.append(
            f"| {case} | {cell(scratch)} | {cell(moved)} | {ratio} | "
            f"{scratch['last_success']:.2f} / {moved['last_success']:.2f} |"
        )
    body = "\n".join(lines)
    print(body)
    if args.out is not None:
        command = "urplanner bench transfer " + " ".join(sys.argv[3:])
        write_section(args.out, "bench transfer", command.strip(), body)
    return 0
