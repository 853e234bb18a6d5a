"""``urplanner bench train``: training benchmarks of the APE2 issue (results in docs/).

* ``stable``: wall time until the rolling-100 success rate first reaches 95 %, then the test
  success of the policy on 50 seen goals (exact-check verified).
* ``table``: a reduced Table 7.4 — success per episode bin and reward fluctuation (std of
  the episode rewards) for DDPG, APE2:1C, TD3, APE2:2C, E3AC, APE2:5C over seeds.
* ``cost``: cost per environment interaction (action selection + step + one update) of
  APE2:5C relative to DDPG in the same run, and the batched 5-critic update against one
  critic and against five separate critics.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.agents.config import algorithm_config
from urplanner_core.agents.networks import CriticEnsemble
from urplanner_core.agents.policy import load_policy
from urplanner_core.bench.env_bench import write_section
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.evaluation.policy_eval import evaluate_policy
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.scene.scene import load_scene
from urplanner_core.training.calls import CallConfig
from urplanner_core.training.recipe import SUB_POLICY
from urplanner_core.training.trainer import TrainConfig, Trainer

TABLE_ALGOS = "ddpg,ape2:1,td3,ape2:2,e3ac,ape2:5"


def _parse_algo(spec: str) -> tuple[str, int | None]:
    name, _, k = spec.partition(":")
    return name, (int(k) if k else None)


def _train(args: tuple) -> list[dict[str, object]]:
    scene_name, algo, critics, seed, episodes, max_steps, zeta, stop, threads = args
    scene = load_scene(scene_name)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(
            algo=algo,
            critics=critics,
            episodes=episodes,
            seed=seed,
            out=Path(tmp),
            checkpoint_every=10**9,
            env=EnvConfig(max_steps=max_steps, zeta=zeta),
            calls=CallConfig.paper(),  # the paper's tables: the scene's start, fixed goals
            stop_success=stop,
            threads=threads,
        )
        trainer = Trainer(scene, cfg)
        metrics = trainer.run(progress=False)
        if stop is not None:
            policy = load_policy(Path(tmp) / "policy.pt", scene)
            for select in ("actor", "ape2"):
                result = evaluate_policy(LearnedPlanner(policy, select), scene, "seen", 50)
                metrics[-1][f"test_success_{select}"] = result["success_rate"]
    return metrics


def run_table(
    scene: str,
    algos: list[str],
    seeds: list[int],
    episodes: int,
    bin_size: int,
    max_steps: int,
    zeta: float,
    jobs: int,
) -> str:
    """Markdown table of success per bin and reward fluctuation, mean [min, max] over seeds."""
    jobs_args = [
        (scene, *_parse_algo(a), s, episodes, max_steps, zeta, None, 1)
        for a in algos
        for s in seeds
    ]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        results = list(pool.map(_train, jobs_args))
    bins = [(b, min(b + bin_size, episodes)) for b in range(0, episodes, bin_size)]
    head = "| algorithm | " + " | ".join(f"{a + 1}-{b}" for a, b in bins) + " | RF |"
    lines = [head, "|---|" + "---|" * (len(bins) + 1)]
    for i, algo in enumerate(algos):
        runs = results[i * len(seeds) : (i + 1) * len(seeds)]
        name = algorithm_config(*_parse_algo(algo)).name
        cells = []
        for a, b in bins:
            rates = [100 * np.mean([r["success"] for r in run[a:b]]) for run in runs]
            cells.append(f"{np.mean(rates):.1f} [{min(rates):.1f}, {max(rates):.1f}]")
        rf = [float(np.std([r["reward"] for r in run])) for run in runs]
        cells.append(f"{np.mean(rf):.1f} [{min(rf):.1f}, {max(rf):.1f}]")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_stable(
    scene: str,
    algo: str,
    seed: int,
    max_episodes: int,
    max_steps: int,
    zeta: float,
    threads: int = 1,
) -> str:
    """Time to the first rolling-100 success ≥ 95 % and the test success after it
    (``threads``: torch threads of training, 0 = one per core)."""
    name, critics = _parse_algo(algo)
    args = (scene, name, critics, seed, max_episodes, max_steps, zeta, 0.95, threads)
    metrics = _train(args)
    reached = [r for r in metrics if r["rolling_success"] >= 0.95 and r["episode"] >= 100]
    label = algorithm_config(name, critics).name
    if not reached:
        return (
            f"{label}: rolling-100 success never reached 95 % in {max_episodes} episodes "
            f"({metrics[-1]['wall_time']:.0f} s, final {metrics[-1]['rolling_success']:.2f})"
        )
    row = reached[0]
    last = metrics[-1]
    return (
        f"| algorithm | episodes to 95 % | wall time | test success (actor) | "
        f"test success (APE2 selection) |\n|---|---|---|---|---|\n"
        f"| {label} | {row['episode']} | {row['wall_time']:.0f} s "
        f"({row['wall_time'] / 60:.1f} min) | {100 * last['test_success_actor']:.0f} % | "
        f"{100 * last['test_success_ape2']:.0f} % |"
    )


def _time(fn: object, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def _interaction_cost(scene: object, algo: str, critics: int | None, n: int) -> tuple[str, float]:
    """Seconds per interaction (act + step + store + one update) after a 500-step warm-up."""
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    agent = ActorCriticAgent(
        env.obs_dim, env.action_dim, algorithm_config(algo, critics), 0, offset, scale
    )
    memory = ReplayBuffer(10_000, env.obs_dim, env.action_dim)
    rng = np.random.default_rng(1)
    obs = env.reset()
    for _ in range(500):
        a = rng.uniform(-1, 1, env.action_dim)
        res = env.step(a)
        memory.add(obs, a, res.reward, res.obs, res.terminated)
        obs = env.reset() if res.truncated else res.obs
    obs = env.reset()
    start = time.perf_counter()
    for _ in range(n):
        action = agent.act(obs, rng, True, env.peek)
        res = env.step(action)
        memory.add(obs, action, res.reward, res.obs, res.terminated)
        agent.update(memory.sample(rng, agent.config.batch_size))
        obs = env.reset() if (res.truncated or res.terminated) else res.obs
    return agent.config.name, (time.perf_counter() - start) / n


def run_cost(scene_name: str, interactions: int) -> str:
    """Per-interaction cost of APE2:5C vs DDPG, and the ensemble against separate critics."""
    torch.set_num_threads(1)
    scene = load_scene(scene_name)
    rows = [
        _interaction_cost(scene, algo, k, interactions)
        for algo, k in (("ddpg", None), ("ape2", 1), ("ape2", 5))
    ]
    base = rows[0][1]
    lines = ["| algorithm | ms per interaction | ratio to DDPG |", "|---|---|---|"]
    lines += [f"| {n} | {1e3 * t:.2f} | {t / base:.2f} |" for n, t in rows]
    obs, act = torch.randn(64, 35), torch.randn(64, 7)
    one, five = CriticEnsemble(35, 7, 1), CriticEnsemble(35, 7, 5)
    separate = [CriticEnsemble(35, 7, 1) for _ in range(5)]

    def step(module_list: list[CriticEnsemble]) -> None:
        loss = sum(m(obs, act).pow(2).mean() for m in module_list)
        loss.backward()

    t1, t5 = _time(lambda: step([one]), 200), _time(lambda: step([five]), 200)
    ts = _time(lambda: step(separate), 200)
    lines += [
        "",
        "| critic forward+backward, batch 64 | ms | ratio to 1 critic |",
        "|---|---|---|",
        f"| 1 critic | {1e3 * t1:.2f} | 1.00 |",
        f"| 5 critics, one batched ensemble | {1e3 * t5:.2f} | {t5 / t1:.2f} |",
        f"| 5 critics, a Python loop of modules | {1e3 * ts:.2f} | {ts / t1:.2f} |",
    ]
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench train stable|table|cost``."""
    parser = sub.add_parser("train", help="training benchmarks (stable / table / cost)")
    parser.add_argument("kind", choices=("stable", "table", "cost"))
    parser.add_argument("--scene", default="default")
    parser.add_argument("--algo", default="ape2:5", help="stable: ALGO[:K]")
    parser.add_argument("--algos", default=TABLE_ALGOS, help="table: comma-separated ALGO[:K]")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--bin", type=int, default=100)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--zeta", type=float, default=SUB_POLICY.zeta)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--interactions", type=int, default=300)
    parser.add_argument(
        "--threads", type=int, default=1, help="stable: torch threads (0: one per core)"
    )
    parser.add_argument("--out", type=Path, help="Markdown file for the result section")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run one benchmark, print it and optionally write it into ``--out``."""
    if args.kind == "stable":
        body = run_stable(
            args.scene,
            args.algo,
            args.seed,
            args.episodes,
            args.max_steps,
            args.zeta,
            args.threads,
        )
        command = (
            f"urplanner bench train stable --scene {args.scene} --algo {args.algo} "
            f"--seed {args.seed} --episodes {args.episodes} --max-steps "
            f"{args.max_steps} --zeta {args.zeta} --threads {args.threads}"
        )
    elif args.kind == "table":
        seeds = [int(s) for s in args.seeds.split(",")]
        body = run_table(
            args.scene,
            args.algos.split(","),
            seeds,
            args.episodes,
            args.bin,
            args.max_steps,
            args.zeta,
            args.jobs,
        )
        command = (
            f"urplanner bench train table --scene {args.scene} --algos {args.algos} "
            f"--seeds {args.seeds} --episodes {args.episodes} --bin {args.bin} "
            f"--max-steps {args.max_steps} --zeta {args.zeta} --jobs {args.jobs}"
        )
    else:
        body = run_cost(args.scene, args.interactions)
        command = (
            f"urplanner bench train cost --scene {args.scene} --interactions {args.interactions}"
        )
    print(body)
    if args.out:
        write_section(args.out, f"bench train {args.kind}", command, body)
        print(f"wrote {args.out}")
    return 0
