"""``urplanner fit CELL``: train a new cell's policy until the service answers its calls.

The one command for a new cell (``urplanner train`` stays for experiments). It climbs a
ladder of training recipes (:func:`ladder`), each a :class:`~urplanner_core.training.jobs.
TrainJob` in its own folder under ``OUT``:

1. ``expert``: APE2:5C with data compensation from RRTConnect's verified solutions (the
   demonstrations themselves, ``--expert demos``: ED2's samples collide in obstacle-dense
   cells, and diffusion training costs minutes the budget does not have), starting from
   the behaviour clone of those demonstrations with corrective noisy copies
   (``--bc-start``, :class:`~urplanner_core.training.trainer.TrainConfig`), which is
   validated before the first episode: where it answers the cell, no episode is trained;
   up to 60 % of the budget. Without the clone it validated 100 % at its first validation
   on some generated cells where the recipe had stalled at 62-89 %, and 0 % on others
   after 50 episodes (``docs/benchmarks.md``, "Generated cells");
2. ``recipe``: the former README recipe (APE2:1C, ζ = 5, 300 episodes, no expert data);
   up to 90 % of the budget;
3. ``critics5``: APE2:5C without expert data (Scenario 1 needed five critics), with what is
   left.

Every rung validates through the planner service's pipeline every 50 episodes (fallback
off, 1 mm / 0.01 rad, timed, exact-checked: :meth:`Trainer.evaluate_and_keep_best
<urplanner_core.training.trainer.Trainer.evaluate_and_keep_best>`) and keeps its best
validated policy; DRL runs are not monotone, so the fit keeps the best policy over all
rungs, not the last (success first, then the share its own rollout answered). A rung
ends when its validation reaches ``target`` (the cell is answered: the fit stops, unless
the policy's own rollout answered less than ``rollout_target`` of the calls and a later
rung is left: that rung tries for a policy whose rollout does the work), when it
*stalls* (:data:`STALL_EVALS` validations in a row without a better one, while below
``target``: the next rung starts), when its episodes
are done, or at its share of the budget (wall time of all rungs, the expert data included;
the next rung starts; a rung without a validation yet goes on to its first) or the
budget's end. Each rung's run is told to validate by the budget's end less one validation
cycle (``urplanner train --validate-by``): the behaviour clone skips the correction rounds
that would end later, so a slow machine validates (and the fit installs) the clone rather
than stopping the rung in its rounds with nothing validated (a generated bookshelf cell's
8-minute fit on a loaded machine installed nothing that way).

The chosen policy is installed where the service finds it: ``POLICIES/<scene name>.pt``
with a folder ``POLICIES/<scene name>/`` holding ``fit.json`` (what was tried, why it
stopped, each rung's validation), the chosen run's metrics and plots, the expert rung's
verified RRTConnect demonstrations (``demos.npz``, the planner's ``demos`` stage) and the
policy's stage evidence (``stages.json``, measured after the install). A policy file
there that no fit of this cell installed is never replaced without ``overwrite``.

Resumable: ``OUT/fit.json`` records every rung; a rerun skips finished rungs (their job
identity covers the scene and the options), resumes a rung that was stopped (its
checkpoint) and goes on while the budget lasts, so a rerun with a larger ``--budget``
continues a fit that ran out of time.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from urplanner_core.demonstrations import DEMOS_FILE
from urplanner_core.errors import UserError
from urplanner_core.training.jobs import JobError, JobStopped, TrainJob, _read_json, run_jobs

#: Format of ``fit.json``.
FIT_FORMAT = "urplanner-fit"
#: Validations in a row without a better one after which a rung below the target stops.
STALL_EVALS = 3
#: A rung is not started with less budget than this left (s): one validation cycle.
MIN_RUNG_S = 60.0
#: Episodes between validations in every rung.
EVAL_EVERY = 50
#: Goals of each validation class (seen, sequence, jittered).
EVAL_GOALS = 15
#: Behaviour-cloning steps of the expert rung's start (``urplanner train --bc-start``) and
#: its correction rounds (``--bc-rounds``). On generated shelf and cage cells the clone
#: alone validated 73 % and 69 %, with corrective copies at full speed 98 % and 87 %, and
#: after two correction rounds 100 % and 96 % (45 validation calls, before any episode).
BC_START = 6000
BC_ROUNDS = 2
#: Wall time of the expert rung's RRTConnect demonstrations (s; ``--demo-budget``): on a
#: generated bins cell where RRTConnect took 2-4 s per query and missed half of them, the
#: 125 demonstrations alone took 866 s of a 900 s budget.
DEMO_BUDGET_S = 240.0
#: Share of the validation calls the policy's own rollout must answer for a rung at the
#: target to end the fit. On a generated shelf cell the expert rung's behaviour clone
#: validated 100 %, but its rollout answered 40 % (the later stages the rest, slower); the
#: recipe rung alone reached 100 % with its rollout answering 100 %, in 74 s.
ROLLOUT_TARGET = 0.9
#: Why a rung stopped at the end of the whole budget.
BUDGET_SPENT = "the budget is spent"


@dataclass(frozen=True)
class Rung:
    """One training recipe of the fit's ladder.

    Attributes:
        name: label (its run folder ``OUT/<k>_<name>``).
        why: why the fit tries it (printed, and recorded in ``fit.json``).
        args: its ``urplanner train`` options (validation and stop options are added).
        share: the most of the whole budget it may take while later rungs wait (the last
            rung that runs takes what is left).
    """

    name: str
    why: str
    args: tuple[str, ...]
    share: float = 1.0


def ladder(
    seed: int = 0,
    episodes: int | None = None,
    eval_every: int = EVAL_EVERY,
    eval_goals: int = EVAL_GOALS,
) -> tuple[Rung, ...]:
    """The fit's recipes, cheapest first (module docstring); ``seed`` seeds the first and
    each later rung takes the next seed, so a rung is not a rerun of the one before.
    ``episodes`` replaces every rung's episode count (tests, quick benches)."""
    base = ("--zeta", "5", "--eval-every", str(eval_every), "--eval-goals", str(eval_goals))

    def count(default: int) -> str:
        return str(episodes if episodes is not None else default)

    return (
        Rung(
            "expert",
            "APE2:5C with data compensation from RRTConnect's verified solutions "
            "(k = 5 per sub-area), starting from their behaviour clone",
            (
                "--critics", "5", "--episodes", count(400), "--seed", str(seed),
                "--expert", "demos", "--use", "dc", "--demos-per-area", "5",
                "--expert-period", "200", "--demo-budget", f"{DEMO_BUDGET_S:g}",
                "--bc-start", str(BC_START), "--bc-rounds", str(BC_ROUNDS), *base,
            ),
            share=0.6,
        ),
        Rung(
            "recipe",
            "the former README recipe: APE2:1C, zeta 5, no expert data",
            ("--critics", "1", "--episodes", count(300), "--seed", str(seed + 1), *base),
            share=0.9,
        ),
        Rung(
            "critics5",
            "five critics (APE2:5C) without expert data: cells where one critic makes no "
            "progress",
            ("--critics", "5", "--episodes", count(300), "--seed", str(seed + 2), *base),
        ),
    )  # fmt: skip


@dataclass(frozen=True)
class FitConfig:
    """Settings of a fit.

    Attributes:
        budget_s: wall time all rungs together may take (s), expert data included.
        target: validation success (mean over the seen, sequence and jittered classes)
            at which the cell counts as answered.
        seed: seed of the first rung.
        threads: torch threads of each training (``urplanner train --threads``).
        rungs: names of the ladder's rungs to climb, in order (default: all).
        episodes: every rung's episodes (``None``: the ladder's, 300 / 300 / 400).
        eval_every: episodes between validations.
        eval_goals: goals of each validation class.
        evidence_calls: calls per class of the stage evidence measured once the policy is
            installed (:mod:`~urplanner_core.evaluation.stage_evidence`: the order the
            pipeline runs its later stages in); 0 measures none.
        rollout_target: the share of validation calls the policy's own rollout must answer
            (no later stage) for a rung at ``target`` to end the fit; below it the next
            rung runs within the budget, and the best over all rungs is installed (success
            first, then the rollout share).
    """

    budget_s: float = 900.0
    target: float = 0.95
    seed: int = 0
    threads: int = 1
    rungs: tuple[str, ...] = ()
    episodes: int | None = None
    eval_every: int = EVAL_EVERY
    eval_goals: int = EVAL_GOALS
    evidence_calls: int = 15
    rollout_target: float = ROLLOUT_TARGET

    def __post_init__(self) -> None:
        if not (math.isfinite(self.budget_s) and self.budget_s > 0):
            raise ValueError(f"FitConfig.budget_s must be > 0, got {self.budget_s}")
        if not 0 < self.target <= 1:
            raise ValueError(f"FitConfig.target must be in (0, 1], got {self.target}")
        if not 0 <= self.rollout_target <= 1:
            raise ValueError(
                f"FitConfig.rollout_target must be in [0, 1], got {self.rollout_target}"
            )
        if self.seed < 0 or self.threads < 0 or self.evidence_calls < 0:
            raise ValueError("FitConfig: seed, threads and evidence_calls must be >= 0")
        if (self.episodes is not None and self.episodes < 1) or min(
            self.eval_every, self.eval_goals
        ) < 1:
            raise ValueError("FitConfig: episodes, eval_every and eval_goals must be >= 1")
        names = [r.name for r in ladder()]
        unknown = [r for r in self.rungs if r not in names]
        if unknown:
            raise ValueError(f"FitConfig.rungs: unknown {unknown} (of {', '.join(names)})")

    def climb(self) -> tuple[Rung, ...]:
        """The rungs this fit climbs."""
        rungs = ladder(self.seed, self.episodes, self.eval_every, self.eval_goals)
        if not self.rungs:
            return rungs
        by_name = {r.name: r for r in rungs}
        return tuple(by_name[name] for name in self.rungs)


@dataclass
class RungResult:
    """What one rung did (a row of ``fit.json``)."""

    name: str
    why: str
    folder: str
    status: str = "pending"
    wall_s: float = 0.0
    success: float | None = None
    episode: int | None = None
    tcp_length_m: float | None = None
    classes: dict[str, float] = field(default_factory=dict)
    rollout_share: float | None = None
    note: str = ""

    def read_validation(self, folder: Path) -> None:
        """Take the best validation of the rung's run in ``folder`` (:func:`_validation`)."""
        (
            self.success,
            self.episode,
            self.tcp_length_m,
            self.classes,
            self.rollout_share,
        ) = _validation(folder)

    def line(self) -> str:
        """One line for the terminal."""
        if self.success is None:
            result = "no validated policy"
        else:
            per = ", ".join(f"{k} {100 * v:.0f}%" for k, v in self.classes.items())
            result = f"validated {100 * self.success:.0f}% ({per}) at episode {self.episode}"
            if self.rollout_share is not None:
                result += f", {100 * self.rollout_share:.0f}% by the policy's own rollout"
        note = f"; {self.note}" if self.note else ""
        return f"{self.name}: {self.status} after {self.wall_s:.0f} s, {result}{note}"


@dataclass
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        scene: the cell's scene name.
        status: ``answered`` (the target was reached), ``budget`` (the budget ran out
            first), ``ladder`` (every rung ran below the target) or ``failed`` (no rung
            produced a validated policy).
        rungs: every rung tried, in order.
        chosen: the rung whose policy was installed (``None`` when none).
        policy: the installed policy file (``None`` when none).
        wall_s: wall time of all rungs (s), earlier runs of a resumed fit included.
    """

    scene: str
    status: str
    rungs: list[RungResult]
    chosen: str | None
    policy: Path | None
    wall_s: float

    @property
    def success(self) -> float:
        """Validation success of the installed policy (0 when none)."""
        for rung in self.rungs:
            if rung.name == self.chosen and rung.success is not None:
                return rung.success
        return 0.0

    def to_dict(self) -> dict[str, object]:
        """JSON data (``fit.json``'s ``result``)."""
        return {
            "scene": self.scene,
            "status": self.status,
            "chosen": self.chosen,
            "policy": str(self.policy) if self.policy else None,
            "success": self.success,
            "wall_s": self.wall_s,
            "rungs": [vars(r) for r in self.rungs],
        }


Report = Callable[[str], None]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _write_json(path: Path, data: dict[str, object]) -> None:
    from urplanner_core.training.trainer import write_atomic

    write_atomic(path, json.dumps(data, indent=2) + "\n")


Validation = tuple[float | None, int | None, float | None, dict[str, float], float | None]


def _validation(folder: Path) -> Validation:
    """The best validation of a rung's run (``policy_best.json``): success, episode, mean TCP
    length, per-class success, and the share the policy's own rollout answered (``None``
    where the record predates it)."""
    record = _read_json(folder / "policy_best.json")
    if "success_rate" not in record or not (folder / "policy_best.pt").exists():
        return None, None, None, {}, None
    classes = {
        str(k): float(v.get("learned_success", 0.0))
        for k, v in dict(record.get("classes") or {}).items()
        if isinstance(v, dict) and v.get("queries")
    }
    tcp = record.get("tcp_length_m")
    share = record.get("rollout_share")
    return (
        float(record["success_rate"]),
        int(record.get("episode") or 0),
        float(tcp) if tcp is not None else None,
        classes,
        float(share) if isinstance(share, (int, float)) else None,
    )


def _evaluations(folder: Path) -> list[float]:
    """The validation results of a run so far, in order (``metrics.jsonl``)."""
    out: list[float] = []
    try:
        with (folder / "metrics.jsonl").open() as fh:
            for line in fh:
                try:
                    row = json.loads(line)
                except ValueError:
                    continue
                if isinstance(row, dict) and "eval_success" in row:
                    out.append(float(row["eval_success"]))
    except OSError:
        pass
    return out


def stalled(evaluations: list[float], target: float, window: int = STALL_EVALS) -> bool:
    """Whether a run below ``target`` made no better validation in its last ``window``."""
    if len(evaluations) <= window:
        return False
    best_before = max(evaluations[:-window])
    best = max(evaluations)
    return best < target and max(evaluations[-window:]) <= best_before


class _Watch:
    """Ends a rung's job at the budget's end or when its validations stall."""

    def __init__(
        self, folder: Path, deadline: float, target: float, share: bool, budget_end: float
    ) -> None:
        self.folder = folder
        self.deadline = deadline
        self.target = target
        self.share = share
        self.budget_end = budget_end
        self.stop = threading.Event()
        self.reason = ""
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> _Watch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._done.wait(1.0):
            now = time.monotonic()
            if now >= self.budget_end:
                self.reason = BUDGET_SPENT
            elif now >= self.deadline and (not self.share or _evaluations(self.folder)):
                # A rung at its share goes on to its first validation (else its time
                # bought nothing), within the whole budget.
                self.reason = "its share of the budget is spent" if self.share else BUDGET_SPENT
            elif stalled(_evaluations(self.folder), self.target):
                self.reason = f"stalled ({STALL_EVALS} validations without a better one)"
            else:
                continue
            self.stop.set()
            return


def _scene_identity(scene_path: Path) -> tuple[str, str]:
    from urplanner_core.scene.scene import SceneError, load_scene

    try:
        scene = load_scene(scene_path)
    except (SceneError, OSError) as exc:
        raise UserError(f"fit: {exc}") from None
    return scene.name, scene.content_hash


def _install(
    chosen: RungResult, out: Path, policies: Path, name: str, overwrite: bool, record: dict
) -> Path:
    """Copy the chosen rung's policy to ``policies/<name>.pt`` (atomically) with its
    folder ``policies/<name>/``."""
    source = out / chosen.folder / "policy_best.pt"
    target = policies / f"{name}.pt"
    folder = policies / name
    mine = _read_json(folder / "fit.json").get("installed_sha256")
    if target.exists() and not overwrite and _sha256(target) != mine:
        raise UserError(
            f"{target} exists and no fit of this cell installed it; pass --overwrite to "
            "replace it, or --policies DIR to install elsewhere"
        )
    policies.mkdir(parents=True, exist_ok=True)
    folder.mkdir(exist_ok=True)
    for extra in ("metrics.jsonl", "summary.json", "training.png"):
        if (out / chosen.folder / extra).exists():
            shutil.copyfile(out / chosen.folder / extra, folder / extra)
    if (out / chosen.folder / "policy_best.json").exists():
        shutil.copyfile(out / chosen.folder / "policy_best.json", folder / "validation.json")
    # The expert rung's verified demonstrations, for the planner's demos stage.
    demos = sorted(out.glob(f"*/expert/{DEMOS_FILE}"))
    if demos:
        shutil.copyfile(demos[0], folder / f".{DEMOS_FILE}.tmp")
        os.replace(folder / f".{DEMOS_FILE}.tmp", folder / DEMOS_FILE)
    tmp = policies / f".{name}.pt.tmp"
    shutil.copyfile(source, tmp)
    os.replace(tmp, target)
    _write_json(folder / "fit.json", {**record, "installed_sha256": _sha256(target)})
    return target


def fit(
    scene_path: Path,
    out: Path,
    policies: Path,
    config: FitConfig = FitConfig(),
    overwrite: bool = False,
    report: Report = print,
    progress: bool = True,
) -> FitResult:
    """Fit the cell ``scene_path`` (module docstring); ``report`` gets one line per event.

    Raises :class:`UserError` for a scene that does not load, an ``OUT`` that holds a
    fit of another cell, or an installed policy it may not replace.
    """
    from tqdm import tqdm

    scene_path = Path(scene_path)
    name, scene_hash = _scene_identity(scene_path)
    out = Path(out)
    state_path = out / "fit.json"
    state = _read_json(state_path)
    if state and state.get("scene_hash") != scene_hash:
        raise UserError(
            f"{out} holds a fit of another cell (scene '{state.get('scene')}', another "
            "content hash); give a fresh --out, or remove that folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    earlier = {r["name"]: r for r in state.get("rungs", []) if isinstance(r, dict)}
    spent = sum(float(r.get("wall_s", 0.0)) for r in earlier.values())
    results: list[RungResult] = []
    status = "ladder"
    reached = False  # a rung reached the target below the rollout target
    threads = ("--threads", str(config.threads))
    for k, rung in enumerate(config.climb()):
        folder = f"{k}_{rung.name}"
        old = earlier.get(rung.name, {})
        result = RungResult(rung.name, rung.why, folder, wall_s=float(old.get("wall_s", 0.0)))
        results.append(result)
        remaining = config.budget_s - spent
        last = k == len(config.climb()) - 1
        allowed = remaining if last else min(remaining, rung.share * config.budget_s)
        job = TrainJob(
            rung.name,
            scene_path,
            out / folder,
            (*rung.args, "--stop-validation", f"{config.target:g}", *threads),
            # The behaviour clone's correction rounds leave one validation cycle before
            # the budget's end: a rung stopped before its first validation installs nothing.
            validate_by=time.time() + remaining - MIN_RUNG_S,
        )
        if not job.done and remaining < MIN_RUNG_S:
            # Too little budget to go on: a rung that ran before keeps its record and its
            # validated policy (a rerun with the same budget installs the fit's best).
            result.status = str(old.get("status", "not started"))
            left = f"{max(remaining, 0):.0f} s of the budget left"
            result.note = str(old.get("note", "")) or left
            result.read_validation(out / folder)
            status = "budget"
            continue
        report(f"fit {name}: {rung.name}: {rung.why}")
        t0 = time.monotonic()
        with (
            _Watch(
                out / folder, t0 + allowed, config.target, allowed < remaining, t0 + remaining
            ) as watch,
            tqdm(total=job.episodes, desc=rung.name, unit="ep", disable=not progress) as bar,
        ):

            def moved(_job: TrainJob, done: int, _total: int) -> None:
                bar.n = done
                bar.refresh()

            try:
                run_jobs([job], progress=moved, stop=watch.stop)
                result.status = "done"
            except JobStopped:
                result.status = "stopped"
                result.note = watch.reason
            except JobError as exc:
                result.status = "failed"
                result.note = str(exc).strip().splitlines()[-1][:300]
        wall = time.monotonic() - t0
        result.wall_s += wall
        spent += wall
        result.read_validation(out / folder)
        report(f"fit {name}: {result.line()}")
        _write_json(state_path, _state(name, scene_hash, config, results, status, None))
        if result.success is not None and result.success >= config.target:
            share = result.rollout_share
            if share is None or share >= config.rollout_target or last:
                status = "answered"
                break
            reached = True
            report(
                f"fit {name}: {rung.name} reached the target, but its own rollout answered "
                f"{100 * share:.0f}% (< {100 * config.rollout_target:.0f}%): the next rung "
                "tries for a policy whose rollout does the work"
            )
        if watch.reason == BUDGET_SPENT or spent >= config.budget_s - MIN_RUNG_S:
            status = "budget"
            break
    candidates = [r for r in results if r.success is not None]
    chosen = None
    if candidates:
        chosen = max(
            candidates,
            key=lambda r: (
                r.success,
                r.rollout_share or 0.0,
                -(r.tcp_length_m if r.tcp_length_m is not None else 1e9),
            ),
        )
        if reached:
            # A rung reached the target; its rollout share sent the fit on to the next rung.
            status = "answered"
    else:
        status = "failed"
    policy = None
    record = _state(name, scene_hash, config, results, status, chosen)
    if chosen is not None:
        policy = _install(chosen, out, Path(policies), name, overwrite, record)
    _write_json(state_path, record)
    result = FitResult(name, status, results, chosen.name if chosen else None, policy, spent)
    why = {
        "answered": f"validation reached the target {100 * config.target:.0f}%"
        + (
            ""
            if chosen is None or (chosen.rollout_share or 0.0) >= config.rollout_target
            else f" (no rung's own rollout reached {100 * config.rollout_target:.0f}%)"
        ),
        "budget": f"the budget ({config.budget_s:.0f} s) is spent",
        "ladder": "every rung ran below the target",
        "failed": "no rung produced a validated policy",
    }[status]
    if policy is not None and config.evidence_calls:
        _measure_evidence(scene_path, Path(policies), config.evidence_calls, report, progress)
    if policy is not None:
        report(
            f"fit {name}: stopped: {why}; installed {chosen.name}'s policy "
            f"(validation {100 * chosen.success:.0f}%) as {policy} after {spent:.0f} s"
        )
    else:
        report(f"fit {name}: stopped: {why}; nothing installed after {spent:.0f} s")
    return result


def _measure_evidence(
    scene_path: Path, policies: Path, calls: int, report: Report, progress: bool
) -> None:
    """The installed policy's stage evidence (``POLICIES/<name>/stages.json``)."""
    from tqdm import tqdm

    from urplanner_core.evaluation.stage_evidence import MEASURE_CLASSES, measure_and_store
    from urplanner_core.scene.scene import load_scene

    scene = load_scene(scene_path)
    total = calls * len(MEASURE_CLASSES)
    with tqdm(total=total, desc="stage evidence", unit="call", disable=not progress) as bar:
        evidence, target, _ = measure_and_store(scene, policies, calls, progress=bar.update)
    report(
        f"fit {scene.name}: stage evidence: the direct rollouts answered {evidence.direct} "
        f"of {evidence.calls} calls; the later stages' tries are in {target}"
    )


def _state(
    name: str,
    scene_hash: str,
    config: FitConfig,
    results: list[RungResult],
    status: str,
    chosen: RungResult | None,
) -> dict[str, object]:
    return {
        "format": FIT_FORMAT,
        "scene": name,
        "scene_hash": scene_hash,
        "budget_s": config.budget_s,
        "target": config.target,
        "seed": config.seed,
        "status": status,
        "chosen": chosen.name if chosen else None,
        "wall_s": sum(r.wall_s for r in results),
        "rungs": [vars(r) for r in results],
    }


def parse_duration(text: str) -> float:
    """Seconds of ``90``, ``90s``, ``10m``, ``1.5h``; :class:`ValueError` otherwise."""
    raw = text.strip().lower()
    scale = {"s": 1.0, "m": 60.0, "h": 3600.0}.get(raw[-1:], None)
    number = raw[:-1] if scale is not None else raw
    try:
        value = float(number) * (scale or 1.0)
    except ValueError:
        raise ValueError(f"not a duration: {text!r} (e.g. 600, 90s, 10m, 1.5h)") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"a duration must be > 0: {text!r}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner fit``."""
    parser = sub.add_parser(
        "fit",
        help="train a new cell's policy until the service answers its calls (escalating)",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("cell", help="scene name or YAML path of the cell")
    parser.add_argument(
        "--budget",
        default="15m",
        help="wall time for all training (e.g. 600, 10m, 1h; default 15m); a rerun with a "
        "larger budget continues",
    )
    parser.add_argument(
        "--out", type=Path, help="run folder (default runs/fit/<scene name>); resumable"
    )
    parser.add_argument(
        "--policies",
        type=Path,
        help="where to install the policy (default models/policies, where the service looks)",
    )
    parser.add_argument(
        "--target",
        type=float,
        default=FitConfig.target,
        help="validation success that counts as answered (default 0.95)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the first rung")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads per training (0: all cores)"
    )
    parser.add_argument(
        "--rungs",
        default="",
        help=f"rungs to climb, comma-separated (default all: "
        f"{', '.join(r.name for r in ladder())})",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an installed policy of that name that no fit of this cell wrote",
    )
    parser.add_argument(
        "--episodes", type=int, help="every rung's episodes (default the ladder's: 300/300/400)"
    )
    parser.add_argument(
        "--eval-every", type=int, default=EVAL_EVERY, help="episodes between validations"
    )
    parser.add_argument(
        "--eval-goals", type=int, default=EVAL_GOALS, help="goals of each validation class"
    )
    parser.add_argument(
        "--evidence-calls",
        type=int,
        default=FitConfig.evidence_calls,
        help="calls per class of the installed policy's stage evidence (0: none)",
    )
    parser.add_argument(
        "--rollout-target",
        type=float,
        default=ROLLOUT_TARGET,
        help="share of validation calls the policy's own rollout must answer for a rung at "
        f"the target to end the fit (default {ROLLOUT_TARGET:g}; 0: success alone)",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the fit; exit 0 when the cell's calls are answered, 1 otherwise."""
    from urplanner_core.robot.model import models_dir

    try:
        config = FitConfig(
            budget_s=parse_duration(args.budget),
            target=args.target,
            seed=args.seed,
            threads=args.threads,
            rungs=tuple(r.strip() for r in args.rungs.split(",") if r.strip()),
            episodes=args.episodes,
            eval_every=args.eval_every,
            eval_goals=args.eval_goals,
            evidence_calls=args.evidence_calls,
            rollout_target=args.rollout_target,
        )
    except ValueError as exc:
        raise UserError(f"fit: {exc}") from None
    name, _ = _scene_identity(Path(args.cell))
    scene_path = _scene_path(args.cell)
    out = args.out or Path("runs") / "fit" / name
    policies = args.policies or models_dir() / "policies"
    result = fit(scene_path, out, policies, config, args.overwrite, progress=not args.no_progress)
    return 0 if result.status == "answered" else 1


def _scene_path(cell: str) -> Path:
    """The YAML file of a scene name or path (as :func:`load_scene` resolves it)."""
    from urplanner_core.robot.model import models_dir

    source = Path(cell)
    if not source.suffix and not source.exists():
        source = models_dir() / "scenes" / f"{source}.yaml"
    return source
