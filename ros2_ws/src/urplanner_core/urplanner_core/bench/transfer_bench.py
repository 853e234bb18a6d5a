"""``urplanner bench transfer``: time to a stable policy from a base policy vs from scratch.

The paper's Sec. VIII cases, built from a base scene (``--scene``, whose policy is
``--base``):

- ``raised`` / ``lowered``: the target region moved up / down by ``--shift`` (10 cm);
- ``smaller``: every obstacle not named in ``--keep`` (the support surface) scaled by
  ``--shrink`` (0.8) about its centre;
- ``larger``: those obstacles stretched upwards by ``--stretch`` (1.3× their height, the
  bottom face kept).

For each case and each ``--seeds`` seed two runs train in the same command on the same
machine, through the job interface (:mod:`urplanner_core.training.jobs`, ``--parallel`` at a
time): from scratch, and ``--init-from BASE`` with ``--transfer-set`` overrides (default
``lr_actor=2e-4 anchor=0.5``: a 5× lower actor learning rate, and the transfer anchor of
:class:`~urplanner_core.agents.config.AgentConfig`, which pulls the actor toward the base
policy's action with a weight that decays to 0 over 100k updates; the base's actor already
works, and free updates through critics that have not yet fitted the new cell undo it).
Both use the README's recipe and evaluate every ``--eval-every`` episodes through the
service pipeline; a transfer run validates the base policy first (episode 0). *Time to
stable* is the training time (the run's ``wall_time``, evaluation excluded) at the first
evaluation that reaches ``--stable`` validation success and is not followed by one below
it; the table gives it with the episodes and the last validation success. Where scratch
never got stable, the ratio is bounded by scratch's whole training time (``< r``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.scene.scene import Scene, load_scene, save_scene, scene_from_dict
from urplanner_core.training.jobs import TrainJob, run_jobs
from urplanner_core.training.recipe import SUB_POLICY

CASES = ("raised", "lowered", "smaller", "larger")
#: Default ``--transfer-set``: a 5x lower actor learning rate and the transfer anchor
#: (its default weight, named so the table says it).
TRANSFER_SET = ("lr_actor=2e-4", "anchor=0.5")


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


def time_to_stable(
    rows: list[dict[str, object]], threshold: float, base: float | None = None
) -> dict[str, object]:
    """When a run's validation became stable (module docstring) from its metrics rows;
    ``base``: a transfer run's validation of the base policy before its first episode
    (episode 0, no training time)."""
    evals = [r for r in rows if "eval_success" in r]
    if base is not None:
        evals.insert(0, {"episode": 0, "wall_time": 0.0, "eval_success": base})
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


def _base_validation(out: Path) -> float | None:
    """The base policy's validation a transfer run recorded (``summary.json``)."""
    try:
        value = json.loads((out / "summary.json").read_text()).get("init_from_validation")
    except (OSError, ValueError):
        return None
    return float(value) if isinstance(value, (int, float)) else None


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
    parser.add_argument("--episodes", type=int, default=SUB_POLICY.episodes)
    parser.add_argument("--eval-every", type=int, default=25)
    parser.add_argument("--eval-goals", type=int, default=SUB_POLICY.eval_goals)
    parser.add_argument("--stable", type=float, default=0.9, help="validation success")
    parser.add_argument(
        "--transfer-set",
        action="append",
        default=None,
        metavar="FIELD=VALUE",
        help="AgentConfig overrides of the transfer runs (default: "
        f"{' '.join(TRANSFER_SET)})",
    )
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds")
    parser.add_argument("--parallel", type=int, default=1, help="runs at a time")
    parser.add_argument("--work", type=Path, default=Path("out/bench_transfer"))
    parser.add_argument("--out", type=Path, help="Markdown file for the result section")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train each case from scratch and from the base, then print the table."""
    base = load_scene(args.scene)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    keep = tuple(k.strip() for k in args.keep.split(",") if k.strip())
    overrides = list(args.transfer_set if args.transfer_set is not None else TRANSFER_SET)
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    if not seeds or args.parallel < 1:
        raise ValueError("bench transfer: --seeds needs one seed at least, --parallel >= 1")
    recipe = list(
        replace(
            SUB_POLICY,
            episodes=args.episodes,
            eval_every=args.eval_every,
            eval_goals=args.eval_goals,
        ).args()
    )
    transfer = ["--init-from", str(Path(args.base).resolve())]
    for item in overrides:
        transfer += ["--set", item]
    jobs = []
    for case in cases:
        scene = case_scene(base, case, args.shift, args.shrink, args.stretch, keep)
        folder = args.work / case
        folder.mkdir(parents=True, exist_ok=True)
        save_scene(scene, folder / "scene.yaml")
        for seed in seeds:
            for kind, extra in (("scratch", ()), ("transfer", tuple(transfer))):
                jobs.append(
                    TrainJob(
                        f"{case}/{_run_name(kind, seed, seeds)}",
                        folder / "scene.yaml",
                        folder / _run_name(kind, seed, seeds),
                        (*recipe, "--seed", str(seed), *extra),
                    )
                )

    def progress(job: TrainJob, done: int, total: int) -> None:
        if done == total or done % 50 == 0:
            print(f"  {job.name}: {done}/{total} episodes", flush=True)

    run_jobs(jobs, parallel=args.parallel, progress=progress)
    lines = [
        f"Base policy `{args.base}` (scene `{base.name}`); stable = validation success ≥ "
        f"{args.stable:g} at every evaluation from then on (every {args.eval_every} episodes, "
        f"{args.eval_goals} calls per class; a transfer run's episode 0 is the base policy "
        f"itself); transfer overrides: {', '.join(overrides)}; seeds {args.seeds}.",
        "",
        "| case | seed | from scratch: time to stable (episode) "
        "| transfer: time to stable (episode) | ratio | base validation "
        "| transfer, trained policies only: time to stable (episode) | ratio "
        "| last validation scratch / transfer |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(r: dict[str, object]) -> str:
        if r["time_s"] is None:
            return f"not stable in {args.episodes} episodes"
        return f"{r['time_s']:.0f} s ({r['episode']})"

    for case in cases:
        for seed in seeds:
            folder = args.work / case
            scratch = time_to_stable(
                _rows(folder / _run_name("scratch", seed, seeds)), args.stable
            )
            out = folder / _run_name("transfer", seed, seeds)
            base_success = _base_validation(out)
            moved = time_to_stable(_rows(out), args.stable, base_success)
            # The same without the base's episode-0 validation: the first stable policy
            # that the transfer run trained.
            trained = time_to_stable(_rows(out), args.stable)
            whole = _total_time(folder, "scratch", seed, seeds)
            shown = "–" if base_success is None else f"{base_success:.2f}"
            lines.append(
                f"| {case} | {seed} | {cell(scratch)} | {cell(moved)} | "
                f"{_ratio(moved, scratch, whole)} | {shown} | {cell(trained)} | "
                f"{_ratio(trained, scratch, whole)} | "
                f"{scratch['last_success']:.2f} / {moved['last_success']:.2f} |"
            )
    body = "\n".join(lines)
    print(body)
    if args.out is not None:
        command = "urplanner bench transfer " + " ".join(sys.argv[3:])
        write_section(args.out, "bench transfer", command.strip(), body)
    return 0


def _ratio(moved: dict[str, object], scratch: dict[str, object], whole: float) -> str:
    """Transfer / scratch time to stable; ``< r`` bounded by scratch's whole training time
    ``whole`` when scratch never got stable; ``–`` when transfer did not."""
    if moved["time_s"] is None:
        return "–"
    if scratch["time_s"] is None:
        return f"< {float(moved['time_s']) / whole:.2f}"
    return f"{float(moved['time_s']) / max(float(scratch['time_s']), 1e-9):.2f}"


def _run_name(kind: str, seed: int, seeds: list[int]) -> str:
    """``scratch`` / ``transfer``, with ``_s{seed}`` when several seeds run."""
    return kind if len(seeds) == 1 else f"{kind}_s{seed}"


def _total_time(folder: Path, kind: str, seed: int, seeds: list[int]) -> float:
    """The training time of a whole run (its last metrics row), > 0."""
    rows = _rows(folder / _run_name(kind, seed, seeds))
    return max(float(rows[-1]["wall_time"]) if rows else 0.0, 1e-9)
