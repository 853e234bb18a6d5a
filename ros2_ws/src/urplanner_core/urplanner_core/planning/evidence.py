"""Stage order from evidence: which later stage answers a policy's misses, and at what cost.

After the direct rollouts, the chain holds a dozen learned stages (servo, demos, proxy,
nominal, via, home, retreat, each toward the goal and toward the upright pose). Which of
them answers the calls a policy's own rollouts miss, and how fast, depends on the cell: on
one a via leg answers most misses in 30 ms, on another only the retreat does. The evidence
is measured once per policy, at fit time (:func:`~urplanner_core.evaluation.stage_evidence.
measure_stages`, ``urplanner stages measure``): the workcell call classes go through the
service pipeline; every call the direct rollouts miss is then tried by each later stage
alone, and each stage's tries, answers and wall time are stored beside the policy, in
``POLICIES/<policy>/stages.json``, bound to the policy file by its SHA-256.

With evidence of at least :data:`MIN_MISSES` misses, the pipeline runs the later stages in
the order of least expected time to an answer: for stages tried one after another until
one answers, sorting by ``cost / success probability`` minimizes the expected time (the
classic sequential-search rule), with the probability Laplace-smoothed (``(answers + 1) /
(tries + 2)``) so a stage seen on few misses is not ranked on luck. Stages that answered
none of the misses go last. With the fallback on, a stage that answered none of at least
:data:`MIN_SKIP` misses is not run at all (it cannot help, and RRTConnect gets the time),
and the learned stages stop at :data:`STOP_MARGIN` times the latest a measured miss was
answered in that order (at least :data:`STOP_FLOOR`), not only at ``learned_budget``;
with the fallback off every stage still runs, in that order, so no answer is lost. The
direct rollouts stay first and the fallback last. A missing, stale (another policy file)
or malformed evidence file leaves the default order and says why
(``PlanningPipeline.evidence_notes``); it never stops the pipeline from loading.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from urplanner_core.errors import UserError
from urplanner_core.safe_io import InputFileError, read_text_bounded, write_atomically

#: ``format`` of ``stages.json``.
EVIDENCE_FORMAT = "urplanner-stage-evidence"
#: The evidence file in the policy's folder.
EVIDENCE_FILE = "stages.json"
#: Fewer measured misses than this: the default order stays (too little to rank on).
MIN_MISSES = 3
#: With the fallback on, a stage that answered none of at least this many misses is skipped.
MIN_SKIP = 10
#: With the fallback on, the learned stages stop this many times the latest a measured miss
#: was answered after the request began (:meth:`StageEvidence.stop_after`), ...
STOP_MARGIN = 3.0
#: ... and never before this (s): a loaded machine runs the same stages slower.
STOP_FLOOR = 0.25
#: The fixed ends of the chain: the direct rollouts first, the fallback last.
FIRST, LAST = "rollouts", "fallback"


class EvidenceError(UserError, ValueError):
    """An evidence file that cannot be used (the message names the file and the field)."""


@dataclass(frozen=True)
class StageRecord:
    """One later stage on the measured misses.

    Attributes:
        tries: misses it was tried on.
        answers: misses it answered (a verified trajectory).
        seconds: wall time of all its tries (s).
    """

    tries: int
    answers: int
    seconds: float

    def __post_init__(self) -> None:
        if self.tries < 0 or not 0 <= self.answers <= self.tries:
            raise ValueError("StageRecord: 0 <= answers <= tries needed")
        if not (math.isfinite(self.seconds) and self.seconds >= 0):
            raise ValueError("StageRecord: seconds must be finite and >= 0")

    @property
    def expected_cost(self) -> float:
        """Mean seconds per try over the smoothed answer probability: the sort key."""
        per_try = self.seconds / max(self.tries, 1)
        return per_try * (self.tries + 2) / (self.answers + 1)


@dataclass(frozen=True)
class Miss:
    """One call the direct rollouts missed, as every later stage alone answered it.

    Attributes:
        direct_s: wall time of the direct rollouts on it (s).
        stages: stage key → (answered, wall time in s).
    """

    direct_s: float
    stages: Mapping[str, tuple[bool, float]]


@dataclass(frozen=True)
class StageEvidence:
    """The evidence of one policy (module docstring).

    Attributes:
        policy_sha256: SHA-256 of the policy file it was measured with.
        scene_hash: the scene's content hash.
        calls: calls measured.
        direct: calls the direct rollouts answered.
        missed: the ``calls - direct`` misses, each tried by every later stage (keyed by
            :func:`~urplanner_core.planning.chain.stage_key`).
        classes: the call classes measured.
        seed: their seed.
    """

    policy_sha256: str
    scene_hash: str
    calls: int
    direct: int
    missed: tuple[Miss, ...] = ()
    classes: tuple[str, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.direct <= self.calls or len(self.missed) != self.calls - self.direct:
            raise ValueError("StageEvidence: 0 <= direct <= calls, one Miss per miss")

    @property
    def misses(self) -> int:
        """Calls the direct rollouts missed."""
        return self.calls - self.direct

    @property
    def stages(self) -> dict[str, StageRecord]:
        """Stage key → its record over the misses."""
        keys = list(dict.fromkeys(k for miss in self.missed for k in miss.stages))
        out = {}
        for key in keys:
            runs = [miss.stages[key] for miss in self.missed if key in miss.stages]
            out[key] = StageRecord(
                len(runs), sum(int(a) for a, _ in runs), float(sum(t for _, t in runs))
            )
        return out

    def order(self, keys: Sequence[str], fallback: bool) -> tuple[list[str], list[str]]:
        """``keys`` (a chain's stage keys) in the order to run and the keys skipped.

        The direct rollouts stay first and the fallback last; between them the stages
        that answered a miss (by :attr:`StageRecord.expected_cost`), then those without a
        record, then those that answered none (each in the chain's order).
        """
        if self.misses < MIN_MISSES:
            return list(keys), []
        stages = self.stages
        middle = [k for k in keys if k not in (FIRST, LAST)]
        answering = [k for k in middle if k in stages and stages[k].answers > 0]
        answering.sort(key=lambda k: stages[k].expected_cost)  # stable: ties keep order
        skipped = [
            k
            for k in middle
            if fallback
            and k in stages
            and stages[k].answers == 0
            and stages[k].tries >= MIN_SKIP
        ]
        unknown = [k for k in middle if k not in stages]
        useless = [k for k in middle if k in stages and k not in answering + skipped]
        rest = unknown + useless
        head = [k for k in keys if k == FIRST]
        tail = [k for k in keys if k == LAST]
        return head + answering + rest + tail, skipped

    def answered_by(self, order: Sequence[str]) -> float | None:
        """The latest a measured miss was answered when the stages run in ``order``: its
        direct rollouts plus every stage before the first that answered it, plus that one
        (s); ``None`` when no stage answered a miss (or there are too few misses)."""
        if self.misses < MIN_MISSES:
            return None
        latest = None
        for miss in self.missed:
            spent = miss.direct_s
            for key in order:
                if key not in miss.stages:
                    continue
                answered, seconds = miss.stages[key]
                spent += seconds
                if answered:
                    latest = spent if latest is None else max(latest, spent)
                    break
        return latest

    def stop_after(self, order: Sequence[str]) -> float | None:
        """With the fallback on, when the learned stages stop (s after the request began):
        :data:`STOP_MARGIN` × :meth:`answered_by`, at least :data:`STOP_FLOOR`; ``None``
        (the ``learned_budget`` alone) when no later stage answered a measured miss."""
        latest = self.answered_by(order)
        return None if latest is None else max(STOP_FLOOR, STOP_MARGIN * latest)

    def to_dict(self) -> dict[str, object]:
        """The JSON form of ``stages.json``."""
        return {
            "format": EVIDENCE_FORMAT,
            "policy_sha256": self.policy_sha256,
            "scene_hash": self.scene_hash,
            "calls": self.calls,
            "direct": self.direct,
            "classes": list(self.classes),
            "seed": self.seed,
            "missed": [
                {
                    "direct_s": round(miss.direct_s, 6),
                    "stages": {
                        k: [bool(a), round(t, 6)] for k, (a, t) in miss.stages.items()
                    },
                }
                for miss in self.missed
            ],
        }

    @classmethod
    def from_dict(cls, data: object, source: str = "stages.json") -> StageEvidence:
        """Validate ``data`` (:class:`EvidenceError` naming the field otherwise)."""

        def bad(what: str) -> EvidenceError:
            return EvidenceError(f"{source}: {what}")

        def seconds(value: object, where: str) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise bad(f"{where} must be a number of seconds")
            if not (math.isfinite(value) and value >= 0):
                raise bad(f"{where} must be finite and >= 0")
            return float(value)

        if not isinstance(data, dict) or data.get("format") != EVIDENCE_FORMAT:
            raise bad(f"not a stage evidence file (format must be '{EVIDENCE_FORMAT}')")
        for key in ("policy_sha256", "scene_hash"):
            if not isinstance(data.get(key), str):
                raise bad(f"'{key}' must be a string")
        for key in ("calls", "direct", "seed"):
            if not isinstance(data.get(key), int) or isinstance(data.get(key), bool):
                raise bad(f"'{key}' must be an integer")
        if not 0 <= data["direct"] <= data["calls"]:
            raise bad("'direct' must be between 0 and 'calls'")
        classes = data.get("classes")
        if not isinstance(classes, list) or not all(isinstance(c, str) for c in classes):
            raise bad("'classes' must be a list of strings")
        missed = data.get("missed")
        if not isinstance(missed, list) or len(missed) != data["calls"] - data["direct"]:
            raise bad("'missed' must list one entry per miss ('calls' - 'direct')")
        misses = []
        for i, entry in enumerate(missed):
            if not isinstance(entry, dict) or not isinstance(entry.get("stages"), dict):
                raise bad(f"missed[{i}] must be a mapping with 'direct_s' and 'stages'")
            runs = {}
            for key, run in entry["stages"].items():
                if (
                    not isinstance(run, list)
                    or len(run) != 2
                    or not isinstance(run[0], bool)
                ):
                    raise bad(f"missed[{i}].stages.{key} must be [answered, seconds]")
                runs[str(key)] = (run[0], seconds(run[1], f"missed[{i}].stages.{key}"))
            misses.append(Miss(seconds(entry.get("direct_s"), f"missed[{i}].direct_s"), runs))
        return cls(
            data["policy_sha256"],
            data["scene_hash"],
            data["calls"],
            data["direct"],
            tuple(misses),
            tuple(classes),
            data["seed"],
        )


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def evidence_path(policy_path: str | os.PathLike[str]) -> Path:
    """``POLICIES/<name>/stages.json`` of the policy file ``POLICIES/<name>.pt``."""
    source = Path(policy_path)
    return source.parent / source.stem / EVIDENCE_FILE


def write_evidence(path: str | os.PathLike[str], evidence: StageEvidence) -> Path:
    """Write ``evidence`` to ``path`` atomically (its folder is created)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(evidence.to_dict(), indent=2) + "\n"
    return write_atomically(target, lambda tmp: tmp.write_text(text), "stage evidence")


def load_evidence(
    policy_path: str | os.PathLike[str] | None, scene_hash: str
) -> tuple[StageEvidence | None, str]:
    """The evidence of the policy file ``policy_path`` and why there is none (``""``
    when it loaded). A file for another policy file or scene is not used."""
    if policy_path is None:
        return None, "the policy has no file"
    path = evidence_path(policy_path)
    if not path.exists():
        return None, f"no {path} (urplanner stages measure writes it)"
    try:
        text = read_text_bounded(path, "stage evidence file")
        evidence = StageEvidence.from_dict(json.loads(text), str(path))
        sha = file_sha256(policy_path)
    except (InputFileError, EvidenceError) as exc:
        return None, str(exc)
    except json.JSONDecodeError as exc:
        return None, f"{path}: not JSON ({exc})"
    except OSError as exc:
        return None, f"{path}: cannot read it ({exc.strerror or exc})"
    if evidence.policy_sha256 != sha:
        return None, f"{path} was measured with another policy file (rerun stages measure)"
    if evidence.scene_hash != scene_hash:
        return None, f"{path} was measured in another version of the scene"
    return evidence, ""
