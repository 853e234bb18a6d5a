"""``urplanner bench ed2``: the expert-data benchmarks of the ED2 issue (results in docs/).

* ``table``: a reduced Table 7.5 — success per episode bin of E3AC and APE2:5C alone, with
  the BC hybrid policy (Eq. 5.5, μ_BC fitted on the ED2 expert memory) and with data
  compensation (Eq. 5.6) from an expert memory of rollouts of a trained policy (DC-RL) or
  of ED2-diffused trajectories (DC-ED2), mean [min, max] over seeds.
* ``demos``: a reduced Table 8.2 — APE2:5C:DC-ED2 with k demonstrations per sub-area
  behind ED2, with the yield and coverage of each expert memory.
* ``stable``: time to a stable APE2:5C:DC-ED2 policy (rolling-100 success first ≥ 95 %),
  counting the demonstrations, ED2 training, sampling and verification in the total.

Every expert memory is built once per (source, k) into ``--cache`` (``build_expert``'s
cache, keyed by scene, environment and setup) with a fixed expert seed, and shared by all
algorithms and training seeds; its build times are the ones recorded in its ``expert.json``
when it was built.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from urplanner_core.agents.bc import BCPolicy, train_bc
from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.agents.config import algorithm_config
from urplanner_core.bench.env_bench import write_section
from urplanner_core.diffusion.build import ExpertSetup, build_expert
from urplanner_core.diffusion.ddpm import ED2Config
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.scene.scene import Scene, load_scene
from urplanner_core.training.calls import CallConfig
from urplanner_core.training.experiment import ExperimentConfig, build_trainer
from urplanner_core.training.recipe import SUB_POLICY
from urplanner_core.training.trainer import TrainConfig, set_threads

TABLE_VARIANTS = (
    "e3ac,e3ac+bc-ed2,e3ac+dc-rl,e3ac+dc-ed2,ape2:5,ape2:5+bc-ed2,ape2:5+dc-rl,ape2:5+dc-ed2"
)
#: Build-time fields of an ``expert.json`` report, summed into the expert cost.
BUILD_FIELDS = ("demos_s", "ed2_train_s", "ed2_sample_s", "verify_s")


@dataclass(frozen=True)
class Variant:
    """One row: an algorithm, optionally with expert data.

    Attributes:
        algo: ``ddpg`` | ``td3`` | ``e3ac`` | ``ape2``.
        critics: K (``None``: the algorithm's default).
        use: ``None`` (no expert data), ``dc`` (Eq. 5.6) or ``bc`` (Eq. 5.5).
        source: ``ed2`` or ``rl``, the expert memory behind ``use``.
    """

    algo: str
    critics: int | None = None
    use: str | None = None
    source: str | None = None

    @classmethod
    def parse(cls, spec: str) -> Variant:
        """``ALGO[:K][+USE-SOURCE]``, e.g. ``ape2:5+dc-ed2`` or ``e3ac+bc-ed2``."""
        head, _, expert = spec.strip().partition("+")
        name, _, k = head.partition(":")
        use, source = None, None
        if expert:
            use, _, source = expert.partition("-")
            if use not in ("dc", "bc") or source not in ("ed2", "rl"):
                raise ValueError(f"variant {spec!r}: expected +dc-ed2, +dc-rl, +bc-ed2, +bc-rl")
        return cls(name, int(k) if k else None, use, source)

    @property
    def label(self) -> str:
        """The paper's name, e.g. ``APE2:5C:DC-ED2`` or ``E3AC:BC``."""
        name = algorithm_config(self.algo, self.critics).name
        if self.use == "bc":
            return f"{name}:BC" if self.source == "ed2" else f"{name}:BC-{self.source.upper()}"
        if self.use == "dc":
            return f"{name}:DC-{self.source.upper()}"
        return name


@dataclass(frozen=True)
class BenchSetup:
    """What every run of a benchmark shares.

    Attributes:
        scene: scene name or YAML path.
        episodes: training episodes per run (``stable``: the most episodes).
        max_steps: steps per episode.
        zeta: ζ of Eq. 3.10.
        cache: folder of the expert memories (one subfolder per source and k).
        ed2: the ED2 model and its training.
        samples: trajectories ED2 generates (the paper: 800).
        rl_rollouts: rollouts per sub-area of the ``rl`` source (32 × 25 = 800).
        policy: the policy rolled out for ``rl``.
        expert_seed: seeds demonstrations and sampling of every expert memory.
        bc_train_steps: gradient steps of μ_BC.
        bc_phi: φ of Eq. 5.5.
        expert_period: T_B of Eq. 5.6.
        agent_overrides: AgentConfig fields to override (tests use tiny networks).
        progress: show build progress bars.
        reuse_runs: read back identical runs from ``cache/runs`` instead of training again.
    """

    scene: str = "default"
    episodes: int = 200
    max_steps: int = 100
    zeta: float = 5.0
    cache: Path = Path("out/ed2_bench/expert")
    ed2: ED2Config = field(default_factory=ED2Config)
    samples: int = 800
    rl_rollouts: int = 32
    policy: str = "default"
    expert_seed: int = 0
    bc_train_steps: int = 3000
    bc_phi: float = 0.1
    expert_period: float = TrainConfig.expert_period
    agent_overrides: dict[str, object] = field(default_factory=dict)
    progress: bool = False
    reuse_runs: bool = True

    @property
    def env(self) -> EnvConfig:
        """The environment of every run (and the key of the expert memories)."""
        return EnvConfig(max_steps=self.max_steps, zeta=self.zeta)


class Experts:
    """Expert memories and μ_BC networks, built once per (source, k) and shared."""

    def __init__(self, setup: BenchSetup, scene: Scene) -> None:
        self.setup, self.scene = setup, scene
        self._memories: dict[tuple[str, int], tuple[ReplayBuffer, dict[str, object]]] = {}
        self._bc: dict[tuple[str, int], BCPolicy] = {}

    def expert_setup(self, source: str, k: int) -> ExpertSetup:
        """How the EM of ``source`` with k demonstrations is built."""
        s = self.setup
        return ExpertSetup(
            source=source,
            demos_per_area=k,
            samples=s.samples,
            policy=s.policy,
            ed2=replace(s.ed2, seed=s.expert_seed),
            seed=s.expert_seed,
        )

    def memory(self, source: str, k: int) -> tuple[ReplayBuffer, dict[str, object]]:
        """The EM of ``source`` with k demonstrations (``ed2``) and its build report."""
        key = (source, k)
        if key not in self._memories:
            s = self.setup
            folder = s.cache / f"{source}-k{k}"
            expert = self.expert_setup(source, k)
            self._memories[key] = build_expert(self.scene, expert, s.env, folder, s.progress)
        return self._memories[key]

    def experiment(
        self, config: TrainConfig, source: str | None, k: int
    ) -> tuple[ExperimentConfig, tuple[ReplayBuffer, dict[str, object]] | None]:
        """The experiment of ``config`` with the EM of ``source`` (``None``: none), and
        that EM, built once and shared."""
        if source is None:
            return ExperimentConfig(config), None
        s = self.setup
        experiment = ExperimentConfig(
            config,
            expert=self.expert_setup(source, k),
            bc_phi=s.bc_phi,
            bc_steps=s.ed2.horizon,
            bc_train_steps=s.bc_train_steps,
        )
        return experiment, self.memory(source, k)

    def k_of(self, source: str, k: int) -> int:
        """k of ``source``: the ``rl`` source always rolls out ``rl_rollouts`` per sub-area."""
        return self.setup.rl_rollouts if source == "rl" else k

    def bc(self, source: str, k: int) -> BCPolicy:
        """μ_BC fitted on the EM of ``source`` (seeded by the expert seed)."""
        key = (source, k)
        if key not in self._bc:
            memory, _ = self.memory(source, k)
            offset, scale = ReachEnv(self.scene, self.setup.env).observation_normalization()
            hidden = algorithm_config("ddpg", None, **self.setup.agent_overrides).hidden
            self._bc[key], _ = train_bc(
                memory,
                offset,
                scale,
                hidden,
                steps=self.setup.bc_train_steps,
                seed=self.setup.expert_seed,
            )
        return self._bc[key]


def build_cost_s(report: dict[str, object]) -> float:
    """Seconds an expert memory took to build: demonstrations + ED2 training + sampling +
    verification, as recorded in its report."""
    return float(sum(float(report.get(f, 0.0)) for f in BUILD_FIELDS))


def _run_key(experts: Experts, variant: Variant, seed: int, k: int) -> dict[str, object]:
    s = experts.setup
    fields = {f: v for f, v in asdict(s).items() if f not in ("cache", "progress", "reuse_runs")}
    return json.loads(
        json.dumps(
            {
                "scene_hash": experts.scene.content_hash,
                "setup": fields,
                "variant": asdict(variant),
                "seed": seed,
                "k": experts.k_of(variant.source, k) if variant.source else None,
            },
            default=str,
        )
    )


def train_run(
    experts: Experts, variant: Variant, seed: int, k: int = 1
) -> list[dict[str, object]]:
    """Train ``variant`` once with ``seed`` (k: demonstrations per sub-area behind ED2).

    Returns the Trainer's metrics rows. They are kept in ``cache/runs``, and an identical
    run (same scene, setup, variant, seed, k) is read back instead of trained again, so
    ``demos`` reuses the k = 1 runs of ``table``.
    """
    s = experts.setup
    key = _run_key(experts, variant, seed, k)
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    path = s.cache / "runs" / f"{digest}.json"
    if s.reuse_runs and path.exists():
        stored = json.loads(path.read_text())
        if stored.get("key") == key:
            return stored["metrics"]
    config = TrainConfig(
        algo=variant.algo,
        critics=variant.critics,
        episodes=s.episodes,
        seed=seed,
        checkpoint_every=10**9,
        env=s.env,
        calls=CallConfig.paper(),  # the paper's Table 8.2 distribution
        agent_overrides=dict(s.agent_overrides),
        expert_period=s.expert_period,
        use=variant.use or "dc",
    )
    kk = experts.k_of(variant.source, k) if variant.use is not None else k
    bc = experts.bc(variant.source, kk) if variant.use == "bc" else None
    with tempfile.TemporaryDirectory() as tmp:
        experiment, data = experts.experiment(
            replace(config, out=Path(tmp)), variant.source if variant.use else None, kk
        )
        trainer = build_trainer(experts.scene, experiment, progress=False, expert_data=data, bc=bc)
        metrics = trainer.run(progress=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "metrics": metrics}) + "\n")
    return metrics


def bins_of(episodes: int, bin_size: int) -> list[tuple[int, int]]:
    """Episode bins ``[(a, b), …]`` (0-based start, exclusive end) covering ``episodes``."""
    if episodes < 1 or bin_size < 1:
        raise ValueError("bins_of: episodes and bin_size must be >= 1")
    return [(a, min(a + bin_size, episodes)) for a in range(0, episodes, bin_size)]


def _cell(values: Sequence[float]) -> str:
    return f"{np.mean(values):.1f} [{min(values):.1f}, {max(values):.1f}]"


def success_cells(
    runs: Sequence[Sequence[dict[str, object]]], bins: list[tuple[int, int]]
) -> list[str]:
    """Success (%) of each bin, ``mean [min, max]`` over ``runs``."""
    cells = []
    for a, b in bins:
        rates = [100 * float(np.mean([r["success"] for r in run[a:b]])) for run in runs]
        cells.append(_cell(rates))
    return cells


def format_table(
    rows: Sequence[tuple[str, Sequence[Sequence[dict[str, object]]]]],
    episodes: int,
    bin_size: int,
    first: str = "algorithm",
    extra: Sequence[tuple[str, Sequence[str]]] = (),
) -> str:
    """Markdown table: one row per ``(label, runs)``, success per bin, then ``extra`` columns
    (``(header, one cell per row)``)."""
    bins = bins_of(episodes, bin_size)
    head = [first] + [f"{a + 1}-{b}" for a, b in bins] + [h for h, _ in extra]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, (label, runs) in enumerate(rows):
        cells = [label, *success_cells(runs, bins), *(col[i] for _, col in extra)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def expert_summary(source: str, k: int, report: dict[str, object]) -> str:
    """One line on an expert memory: yield, coverage, size, build time."""
    times = ", ".join(f"{f[:-2]} {float(report[f]):.1f} s" for f in BUILD_FIELDS if f in report)
    generated = report.get("generated", 0)
    return (
        f"EM {source} k={k}: {report.get('demonstrations', 0)} demonstrations, "
        f"{report.get('kept', 0)}/{generated} trajectories kept "
        f"(yield {100 * float(report.get('yield', 0.0)):.1f} %), coverage "
        f"{100 * float(report.get('coverage', 0.0)):.0f} % of the sub-areas, "
        f"{report.get('transitions', 0)} transitions; built in {build_cost_s(report):.1f} s "
        f"({times})"
    )


Log = Callable[[str], None]


def _done(log: Log, i: int, n: int, label: str, seed: int, run: list[dict[str, object]]) -> None:
    rate = 100 * float(np.mean([r["success"] for r in run]))
    log(
        f"[{i}/{n}] {label} seed {seed}: {len(run)} episodes, success {rate:.1f} %, "
        f"{float(run[-1]['wall_time']):.0f} s"
    )


def run_table(
    setup: BenchSetup,
    variants: Sequence[str],
    seeds: Sequence[int],
    bin_size: int,
    k: int = 1,
    log: Log = print,
) -> str:
    """Reduced Table 7.5: success per bin of each variant, mean [min, max] over seeds."""
    torch.set_num_threads(1)
    scene = load_scene(setup.scene)
    experts = Experts(setup, scene)
    parsed = [Variant.parse(v) for v in variants]
    rows, n, i = [], len(parsed) * len(seeds), 0
    for variant in parsed:
        runs = []
        for seed in seeds:
            runs.append(train_run(experts, variant, seed, k))
            i += 1
            _done(log, i, n, variant.label, seed, runs[-1])
        rows.append((variant.label, runs))
    used = sorted({(v.source, experts.k_of(v.source, k)) for v in parsed if v.source})
    notes = [expert_summary(src, kk, experts.memory(src, kk)[1]) for src, kk in used]
    body = format_table(rows, setup.episodes, bin_size)
    return body + "".join(f"\n\n{line}" for line in notes)


def run_demos(
    setup: BenchSetup,
    ks: Sequence[int],
    seeds: Sequence[int],
    bin_size: int,
    algo: str = "ape2:5",
    log: Log = print,
) -> str:
    """Reduced Table 8.2: APE2:DC-ED2 with k demonstrations per sub-area behind ED2."""
    torch.set_num_threads(1)
    scene = load_scene(setup.scene)
    experts = Experts(setup, scene)
    variant = Variant.parse(f"{algo}+dc-ed2")
    rows, reports, n, i = [], [], len(ks) * len(seeds), 0
    for k in ks:
        _, report = experts.memory("ed2", k)
        reports.append(report)
        log(expert_summary("ed2", k, report))
        runs = []
        for seed in seeds:
            runs.append(train_run(experts, variant, seed, k))
            i += 1
            _done(log, i, n, f"{variant.label} k={k}", seed, runs[-1])
        rows.append((f"{variant.label}, k = {k}", runs))
    extra = [
        ("demonstrations", [str(r.get("demonstrations", 0)) for r in reports]),
        ("ED2 kept", [f"{r.get('kept', 0)}/{r.get('generated', 0)}" for r in reports]),
        ("coverage", [f"{100 * float(r.get('coverage', 0.0)):.0f} %" for r in reports]),
        ("EM transitions", [str(r.get("transitions", 0)) for r in reports]),
        ("build time", [f"{build_cost_s(r):.0f} s" for r in reports]),
    ]
    return format_table(rows, setup.episodes, bin_size, "algorithm", extra)


def run_stable(
    setup: BenchSetup,
    seeds: Sequence[int],
    k: int = 1,
    algo: str = "ape2:5",
    test_goals: int = 50,
    log: Log = print,
    threads: int = 1,
) -> str:
    """Time to the first rolling-100 success ≥ 95 % of APE2:DC-ED2, expert cost included.

    ``threads``: torch threads of the expert build and of training (0: one per core).
    """
    from urplanner_core.evaluation.policy_eval import evaluate_policy
    from urplanner_core.planning.learned import LearnedPlanner

    set_threads(threads)
    scene = load_scene(setup.scene)
    experts = Experts(setup, scene)
    variant = Variant.parse(f"{algo}+dc-ed2")
    t0 = time.perf_counter()
    _, report = experts.memory("ed2", k)
    build = build_cost_s(report)
    log(f"{expert_summary('ed2', k, report)} (this call: {time.perf_counter() - t0:.1f} s)")
    lines = [
        "| run | episodes to 95 % | expert build | training to 95 % | total | test success |",
        "|---|---|---|---|---|---|",
    ]
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            metrics = _stable_run(experts, variant, seed, k, Path(tmp), threads)
            reached = [r for r in metrics if r["rolling_success"] >= 0.95 and r["episode"] >= 100]
            label = f"{variant.label} k={k}, seed {seed}"
            if not reached:
                last = metrics[-1]
                wall = float(last["wall_time"])
                lines.append(
                    f"| {label} | not reached in {len(metrics)} (final rolling "
                    f"{last['rolling_success']:.2f}) | {build:.0f} s | > {wall:.0f} s | "
                    f"> {build + wall:.0f} s | – |"
                )
                log(lines[-1])
                continue
            row = reached[0]
            train_s = float(row["wall_time"])
            policy = _load(Path(tmp), scene)
            result = evaluate_policy(LearnedPlanner(policy, "ape2"), scene, "seen", test_goals)
            total = build + train_s
            lines.append(
                f"| {label} | {row['episode']} | {build:.0f} s | {train_s:.0f} s | "
                f"{total:.0f} s ({total / 60:.1f} min) | "
                f"{100 * result['success_rate']:.0f} % of {test_goals} seen goals |"
            )
            log(lines[-1])
    return "\n".join(lines) + f"\n\n{expert_summary('ed2', k, report)}"


def _stable_run(
    experts: Experts, variant: Variant, seed: int, k: int, out: Path, threads: int = 1
) -> list[dict[str, object]]:
    """Like :func:`train_run` with the 95 % stop, keeping the policy in ``out``."""
    s = experts.setup
    config = TrainConfig(
        algo=variant.algo,
        critics=variant.critics,
        episodes=s.episodes,
        seed=seed,
        out=out,
        checkpoint_every=10**9,
        env=s.env,
        calls=CallConfig.paper(),
        agent_overrides=dict(s.agent_overrides),
        stop_success=0.95,
        expert_period=s.expert_period,
        use="dc",
        threads=threads,
    )
    experiment, data = experts.experiment(config, "ed2", k)
    return build_trainer(experts.scene, experiment, progress=False, expert_data=data).run(
        progress=False
    )


def _load(out: Path, scene: Scene) -> object:
    from urplanner_core.agents.policy import load_policy

    return load_policy(out / "policy.pt", scene)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench ed2 table|demos|stable``."""
    parser = sub.add_parser("ed2", help="expert-data (ED2 / DC / BC) training benchmarks")
    parser.add_argument("kind", choices=("table", "demos", "stable"))
    parser.add_argument("--scene", default="default")
    parser.add_argument(
        "--variants", default=TABLE_VARIANTS, help="table: comma-separated ALGO[:K][+USE-SOURCE]"
    )
    parser.add_argument("--algo", default="ape2:5", help="demos / stable: ALGO[:K]")
    parser.add_argument("--ks", default="1,5,10,20", help="demos: k per sub-area")
    parser.add_argument("--k", type=int, default=1, help="table / stable: k per sub-area")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--bin", type=int, default=50)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--zeta", type=float, default=SUB_POLICY.zeta)
    parser.add_argument("--samples", type=int, default=800, help="trajectories ED2 generates")
    parser.add_argument("--ed2-steps", type=int, default=ED2Config.train_steps)
    parser.add_argument("--cache", type=Path, default=BenchSetup.cache)
    parser.add_argument(
        "--fresh", action="store_true", help="train every run, even if cache/runs holds it"
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="stable: torch threads (0: one per core)"
    )
    parser.add_argument("--out", type=Path, help="Markdown file for the result section")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run one benchmark, print it and optionally write it into ``--out``."""
    setup = BenchSetup(
        scene=args.scene,
        episodes=args.episodes,
        max_steps=args.max_steps,
        zeta=args.zeta,
        cache=args.cache,
        ed2=ED2Config(train_steps=args.ed2_steps),
        samples=args.samples,
        progress=True,
        reuse_runs=not args.fresh,
    )
    seeds = [int(s) for s in args.seeds.split(",")]
    common = (
        f"--scene {args.scene} --seeds {args.seeds} --episodes {args.episodes} "
        f"--max-steps {args.max_steps} --zeta {args.zeta} --samples {args.samples} "
        f"--ed2-steps {args.ed2_steps}"
    )
    if args.kind == "table":
        body = run_table(setup, args.variants.split(","), seeds, args.bin, args.k)
        command = (
            f"urplanner bench ed2 table --variants {args.variants} --k {args.k} {common} "
            f"--bin {args.bin}"
        )
    elif args.kind == "demos":
        ks = [int(k) for k in args.ks.split(",")]
        body = run_demos(setup, ks, seeds, args.bin, args.algo)
        command = (
            f"urplanner bench ed2 demos --algo {args.algo} --ks {args.ks} {common} "
            f"--bin {args.bin}"
        )
    else:
        body = run_stable(setup, seeds, args.k, args.algo, threads=args.threads)
        command = (
            f"urplanner bench ed2 stable --algo {args.algo} --k {args.k} {common} "
            f"--threads {args.threads}"
        )
    print(body)
    if args.out:
        write_section(args.out, f"bench ed2 {args.kind}", command, body)
        print(f"wrote {args.out}")
    return 0
