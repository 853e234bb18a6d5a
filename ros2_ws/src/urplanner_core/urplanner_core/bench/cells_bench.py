"""``urplanner bench cells``: the method on cells nobody here designed.

For each procedural workcell family (:mod:`urplanner_core.scene.families`) and each of its
bench seeds (:data:`DEFAULT_SEEDS`, fixed before any tuning and recorded in the output),
the cell is generated, fitted with ``urplanner fit`` (the command a user runs for a new
cell: :mod:`urplanner_core.training.fit`) and then asked the workcell call classes
(:mod:`urplanner_core.evaluation.workcell`) through the service pipeline with the fitted
policy (fallback off, request tolerance 1 mm / 0.01 rad) and through IK + RRTConnect on the
same queries (:data:`BENCH_SEED`, not the fit's validation seed). Reported per family:
learned success per class pooled over the cells, RRTConnect's, the share the policy's own
rollout answered (μ(s) / APE2 selection plus the terminal stage, no later stage), time to
policy (the fit's wall time), and the counted causes of the learned misses (the first
rollout's reason: terminal refusals by obstacle, the step cap, overlaps, timing).

Every cell's work lives in ``WORK/<family>/<seed>/`` (``cell.yaml``, ``fit/``,
``policies/``, ``result.json``); a cell whose ``result.json`` was written with the same
settings is not run again, so the bench resumes where it was stopped and can run one
family at a time (``--families``). ``--parallel N`` runs N cells at once in local
processes; ``--ray ADDRESS`` runs each cell as a Ray task (``WORK`` on a shared disk).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from urplanner_core.errors import UserError

#: Bench seeds of every family's cells (fixed before any tuning; cell k uses seed k of
#: this list, and seeds beyond it count on from its last).
DEFAULT_SEEDS = (101, 102, 103)
#: The call classes asked (``unseen10`` is left out: most families' cells have no room
#: 5-10 cm outside their region).
DEFAULT_CLASSES = ("seen", "sequence", "jittered", "unseen5", "rotated", "moving")
#: Seed of the bench's queries (the fit validates on its own, other seed).
BENCH_SEED = 2000
#: Bumped when a change makes earlier cell results incomparable (part of the identity; 2: the
#: demos stage and the stage evidence).
RESULT_FORMAT = 2
#: The classes the acceptance asks >= 95 % on.
CORE_CLASSES = ("seen", "sequence", "jittered")


def cell_seeds(cells: int, seeds: Sequence[int] = DEFAULT_SEEDS) -> list[int]:
    """The first ``cells`` bench seeds (counting on past the end of ``seeds``)."""
    out = list(seeds[:cells])
    while len(out) < cells:
        out.append((out[-1] if out else 0) + 1)
    return out


def cause(response: object) -> str:
    """A short cause of a learned miss: the first candidate's reason, normalized (numbers
    dropped, the obstacle named)."""
    attempts = getattr(response, "attempts", ()) or ()
    text = attempts[0] if attempts else getattr(response, "message", "")
    text = text.split(": ", 1)[1] if ": " in text else text
    obstacle = re.search(r"obstacle '([^']+)'", text)
    if "terminal stage refused" in text:
        return f"terminal refused: {obstacle.group(1) if obstacle else 'an obstacle'}"
    if "terminal stage did not converge" in text:
        return "terminal did not converge"
    if "goal not reached in" in text:
        return "step cap"
    if "overlapped an obstacle" in text:
        return "rollout overlap"
    if "time parameterization" in text:
        return "timing"
    if "clearance" in text:
        return "exact check"
    return re.sub(r"[-+]?\d[\d.e-]*", "#", text)[:60] or "unknown"


def _identity(scene_hash: str, fit: dict[str, object], classes: Sequence[str], n: int) -> str:
    from urplanner_core.training.fit import FitConfig

    config = FitConfig(**{k: tuple(v) if k == "rungs" else v for k, v in fit.items()})
    payload = {
        "format": RESULT_FORMAT,
        "scene": scene_hash,
        "fit": fit,
        # the ladder itself (a changed recipe makes earlier results stale)
        "ladder": [[r.name, list(r.args), r.share] for r in config.climb()],
        "classes": list(classes),
        "n": n,
        "seed": BENCH_SEED,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def bench_cell(
    family: str,
    seed: int,
    work: str,
    fit_config: dict[str, object],
    classes: Sequence[str],
    n: int,
    progress: bool = False,
) -> dict[str, object]:
    """Generate, fit and ask one cell (module docstring); returns its ``result.json``.

    Plain arguments (a Ray task or a spawned process runs it).
    """
    from urplanner_core.bench.workcell_bench import learned_config
    from urplanner_core.evaluation.workcell import (
        classical_pipeline,
        rollout_answered,
        run_class,
        summarize,
    )
    from urplanner_core.planning.pipeline import PlanningPipeline
    from urplanner_core.scene.families import generate
    from urplanner_core.training.fit import FitConfig, fit
    from urplanner_core.training.trainer import write_atomic

    folder = Path(work) / family / str(seed)
    folder.mkdir(parents=True, exist_ok=True)
    cell = generate(family, seed)
    scene_path = folder / "cell.yaml"
    if not scene_path.exists() or scene_path.read_text() != cell.text:
        write_atomic(scene_path, cell.text)
    identity = _identity(cell.scene.content_hash, fit_config, classes, n)
    result_path = folder / "result.json"
    try:
        old = json.loads(result_path.read_text())
    except (OSError, ValueError):
        old = {}
    if isinstance(old, dict) and old.get("identity") == identity:
        return old

    def say(line: str) -> None:
        print(f"[{family} {seed}] {line}", flush=True)

    config = FitConfig(**{k: tuple(v) if k == "rungs" else v for k, v in fit_config.items()})
    fitted = fit(
        scene_path, folder / "fit", folder / "policies", config, report=say, progress=False
    )
    record: dict[str, object] = {
        "identity": identity,
        "family": family,
        "seed": seed,
        "scene": cell.scene.name,
        "scene_hash": cell.scene.content_hash,
        "description": cell.description,
        "fit": fitted.to_dict(),
        "time_to_policy_s": fitted.wall_s,
        "classes": {},
    }
    if fitted.policy is not None:
        scene = cell.scene
        learned = PlanningPipeline(scene, folder / "policies", learned_config())
        classical = classical_pipeline(scene)
        learned.warm_up()
        t0 = time.monotonic()
        for label in classes:
            try:
                calls = run_class(scene, label, n, learned, classical, BENCH_SEED)
            except ValueError as exc:  # no feasible goal of that class in this cell
                record["classes"][label] = {"queries": 0.0, "note": str(exc)}
                continue
            row: dict[str, object] = dict(summarize(calls))
            misses = [c for c in calls if not c.learned.success]
            row["rollout_answered"] = float(sum(rollout_answered(c.learned) for c in calls))
            row["learned_answered"] = float(sum(c.learned.success for c in calls))
            row["classical_answered"] = float(
                sum(c.classical.success for c in calls if c.classical is not None)
            )
            row["causes"] = dict(Counter(cause(c.learned) for c in misses))
            record["classes"][label] = row
            say(
                f"{label}: learned {int(row['learned_answered'])}/{len(calls)}, RRTConnect "
                f"{int(row['classical_answered'])}/{len(calls)}"
            )
        record["bench_s"] = time.monotonic() - t0
    write_atomic(result_path, json.dumps(record, indent=2, default=float) + "\n")
    return record


def _pct(num: float, den: float) -> str:
    return f"{100 * num / den:.0f}%" if den else "-"


def family_rows(results: Sequence[dict[str, object]], classes: Sequence[str]) -> list[dict]:
    """Per family: pooled counts per class, times to policy, causes."""
    families: dict[str, list[dict[str, object]]] = {}
    for r in results:
        families.setdefault(str(r["family"]), []).append(r)
    rows = []
    for family, cells in families.items():
        row: dict[str, object] = {"family": family, "cells": len(cells)}
        row["seeds"] = [int(c["seed"]) for c in cells]
        row["times_s"] = [float(c["time_to_policy_s"]) for c in cells]
        causes: Counter = Counter()
        per: dict[str, dict[str, float]] = {}
        for label in classes:
            tot = {"queries": 0.0, "learned": 0.0, "classical": 0.0, "rollout": 0.0}
            for c in cells:
                cls = dict(c.get("classes") or {}).get(label)
                if not cls:
                    # no policy: the class's queries count as missed only where they exist
                    continue
                tot["queries"] += float(cls.get("queries", 0.0))
                tot["learned"] += float(cls.get("learned_answered", 0.0))
                tot["classical"] += float(cls.get("classical_answered", 0.0))
                tot["rollout"] += float(cls.get("rollout_answered", 0.0))
                causes.update(dict(cls.get("causes") or {}))
            per[label] = tot
        row["classes"] = per
        row["causes"] = dict(causes)
        row["no_policy"] = sum(1 for c in cells if not c.get("classes"))
        rows.append(row)
    return rows


def table(results: Sequence[dict[str, object]], classes: Sequence[str], n: int) -> str:
    """The Markdown table of the per-family results and its legend."""
    rows = family_rows(results, classes)
    head = " | ".join(classes)
    lines = [
        f"Per family: generated cells (bench seeds listed), each fitted by `urplanner fit`, "
        f"then {n} feasible queries per class through the service pipeline with the fitted "
        "policy (fallback off, 1 mm / 0.01 rad); learned success pooled over the family's "
        "cells, RRTConnect (IK + OMPL RRTConnect + simplification, same timing and exact "
        "check) on the same queries in brackets; rollout: the share of all queries the "
        "policy's own rollout answered (no later stage); time to policy: the fit's wall "
        "time per cell (median / max); causes: the first rollout's reason on the misses.",
        "",
        f"| Family | Seeds | Time to policy (min) | {head} | Rollout | Causes of misses |",
        "|---|---|---|" + "---|" * len(classes) + "---|---|",
    ]
    for row in rows:
        times = np.array(row["times_s"]) / 60.0
        cells = []
        queries = rollout = 0.0
        for label in classes:
            t = row["classes"][label]
            queries += t["queries"]
            rollout += t["rollout"]
            cells.append(
                f"{_pct(t['learned'], t['queries'])} ({_pct(t['classical'], t['queries'])})"
                if t["queries"]
                else "-"
            )
        top = Counter(row["causes"]).most_common(3)
        causes = "; ".join(f"{k} ({v})" for k, v in top) or "-"
        if row["no_policy"]:
            causes = f"{row['no_policy']} cell(s) without a policy; " + causes
        lines.append(
            f"| {row['family']} | {', '.join(str(s) for s in row['seeds'])} "
            f"| {np.median(times):.1f} / {times.max():.1f} | " + " | ".join(cells)
            + f" | {_pct(rollout, queries)} | {causes} |"
        )
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench cells``."""
    from urplanner_core.training.fit import EVAL_EVERY, EVAL_GOALS, FitConfig

    parser = sub.add_parser(
        "cells", help="generated cells of every family: urplanner fit, then every call class"
    )
    parser.add_argument(
        "--families", default="all", help="comma-separated families (default all)"
    )
    parser.add_argument("--cells", type=int, default=3, help="cells per family (default 3)")
    parser.add_argument(
        "--seeds",
        help=f"comma-separated bench seeds (default {','.join(map(str, DEFAULT_SEEDS))}, "
        "then counting on)",
    )
    parser.add_argument(
        "--classes", default=",".join(DEFAULT_CLASSES), help="comma-separated call classes"
    )
    parser.add_argument("--n", type=int, default=20, help="queries per class and cell")
    parser.add_argument("--budget", default="15m", help="urplanner fit's budget per cell")
    parser.add_argument("--target", type=float, default=FitConfig.target)
    parser.add_argument("--episodes", type=int, help="urplanner fit --episodes (quick runs)")
    parser.add_argument("--rungs", default="", help="urplanner fit --rungs (default all)")
    parser.add_argument("--eval-every", type=int, default=EVAL_EVERY)
    parser.add_argument("--eval-goals", type=int, default=EVAL_GOALS)
    parser.add_argument(
        "--evidence-calls",
        type=int,
        default=FitConfig.evidence_calls,
        help="urplanner fit --evidence-calls (calls per class of the stage evidence)",
    )
    parser.add_argument(
        "--work", type=Path, default=Path("runs/bench_cells"), help="work folder (resumable)"
    )
    parser.add_argument("--parallel", type=int, default=1, help="cells at once (local)")
    parser.add_argument("--ray", metavar="ADDRESS", help="run each cell as a Ray task")
    parser.add_argument("--out", type=Path, help="Markdown file to write the table into")
    parser.add_argument("--section", default="cells", help="name of the --out section")
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=run)


def _list(text: str, what: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise UserError(f"{what}: give at least one")
    return items


def run(args: argparse.Namespace) -> int:
    """Run the cells (resuming), print the table, write it into ``--out``."""
    from urplanner_core.evaluation.workcell import CLASSES
    from urplanner_core.scene.families import family_names
    from urplanner_core.training.fit import FitConfig, parse_duration

    names = family_names()
    families = names if args.families == "all" else _list(args.families, "--families")
    unknown = [f for f in families if f not in names]
    if unknown:
        raise UserError(f"--families: unknown {unknown} (of {', '.join(names)})")
    classes = _list(args.classes, "--classes")
    if [c for c in classes if c not in CLASSES]:
        raise UserError(f"--classes: unknown {[c for c in classes if c not in CLASSES]}")
    if args.cells < 1 or args.n < 1 or args.parallel < 1:
        raise UserError("--cells, --n and --parallel must be >= 1")
    try:
        seeds = cell_seeds(
            args.cells,
            [int(s) for s in _list(args.seeds, "--seeds")] if args.seeds else DEFAULT_SEEDS,
        )
        config = FitConfig(
            budget_s=parse_duration(args.budget),
            target=args.target,
            episodes=args.episodes,
            eval_every=args.eval_every,
            eval_goals=args.eval_goals,
            rungs=tuple(r.strip() for r in args.rungs.split(",") if r.strip()),
            evidence_calls=args.evidence_calls,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    fit_config = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
    tasks = [(f, s, str(args.work), fit_config, classes, args.n) for f in families for s in seeds]
    print(
        f"bench cells: {len(families)} families x {len(seeds)} cells (seeds "
        f"{', '.join(map(str, seeds))}), fit budget {config.budget_s:.0f} s, {args.n} "
        f"queries per class; work in {args.work}",
        flush=True,
    )
    if args.ray:
        results = _run_ray(tasks, args.ray)
    elif args.parallel == 1:
        results = [bench_cell(*t) for t in tasks]
    else:
        results = _run_local(tasks, args.parallel)
    body = table(results, classes, args.n)
    print(body)
    if args.out:
        from urplanner_core.bench.env_bench import write_section

        command = " ".join(["urplanner", "bench", "cells", *sys.argv[3:]])
        write_section(args.out, args.section, command, body)
        print(f"wrote {args.out}")
    return 0


def _run_local(tasks: list[tuple], parallel: int) -> list[dict[str, object]]:
    """The cells on ``parallel`` spawned worker processes. The workers (and the trainings
    they run) end with this process: they watch it (:func:`~urplanner_core.lifetime.
    exit_with_parent`), and an interrupt here terminates them."""
    import os

    from urplanner_core.lifetime import exit_with_parent

    pool = get_context("spawn").Pool(parallel, exit_with_parent, (os.getpid(),))
    try:
        results = pool.starmap(bench_cell, tasks, chunksize=1)
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.close()
        pool.join()
    return results


def _run_ray(tasks: list[tuple], address: str) -> list[dict[str, object]]:
    try:
        import ray
    except ImportError:
        raise UserError(
            "--ray was given but ray is not installed: pip install 'ray[default]' (or leave "
            "--ray out to run in local processes)"
        ) from None
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(include_dashboard=False)
        else:
            ray.init(address=address)
    try:
        task = ray.remote(num_cpus=1)(bench_cell)
        return ray.get([task.remote(*t) for t in tasks])
    finally:
        if started:
            ray.shutdown()
