"""The planner service's worker pool without ROS: the workers' answers are the pipeline's,
request defaults reach every worker, and a worker killed (SIGKILL) mid-request, dead while
idle or hung answers that request FAILURE while the pool keeps serving and replaces it.

A request is held "mid-request" by stopping its worker (SIGSTOP) before it is sent: the
worker has the request and cannot answer it, whatever the machine's load. Waits are
bounded only to turn a hang into a failure; nothing here depends on how long a plan takes.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np
import pytest

from urplanner_core.execution.planner_pool import PlannerPool, PlannerPoolError
from urplanner_core.execution.planner_process import PipelineSpec
from urplanner_core.planning import errors
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
    PlanningResponse,
)
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene
from urplanner_core.verify import check_path

#: Every test starts worker processes: left out of `make test-fast`.
pytestmark = pytest.mark.slow

SCENE = load_scene("default")
POLICIES = str(models_dir() / "policies")
SPEC = PipelineSpec("default", POLICIES, PipelineConfig())
#: Bounds the waits (a hang guard, not a timing requirement).
HANG_GUARD = 300.0


def goals(n: int, seed: int = 3) -> np.ndarray:
    positions, rotations = SCENE.target_region.sample(np.random.default_rng(seed), n)
    return SCENE.goal_in_base(positions, rotations)


def request(goal: np.ndarray | None = None, **fields: float) -> PlanningRequest:
    goal = goals(1)[0] if goal is None else goal
    return PlanningRequest(goal, SCENE.start_configuration, **fields)


def wait_until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + HANG_GUARD
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


#: Client threads: each request below is planned by a call of its own.
CLIENTS = ThreadPoolExecutor(16, thread_name_prefix="test_client")


def in_threads(pool: PlannerPool, requests: list[PlanningRequest]) -> list[Future]:
    """Each request planned in a client thread of its own."""
    return [CLIENTS.submit(pool.plan, req) for req in requests]


def answers(futures: list[Future]) -> list[PlanningResponse]:
    return [future.result(timeout=HANG_GUARD) for future in futures]


@contextmanager
def stopped(pids: list[int]) -> Iterator[None]:
    """The processes SIGSTOPped in the block, continued after (those still alive)."""
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    try:
        yield
    finally:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass


def each_worker_plans(pool: PlannerPool, req: PlanningRequest) -> list[PlanningResponse]:
    """One request in every worker (all are held until each has one)."""
    workers = pool.pids()
    with stopped(workers):
        threads = in_threads(pool, [req] * len(workers))
        wait_until(lambda: pool.busy_pids() == workers, "not every worker got a request")
    return answers(threads)


def dead(pid: int) -> bool:
    """The process has ended, every thread of it (its leader a zombie until its parent reaps
    it, or gone): its files, the pipe included, are closed."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            state = stat.read().rsplit(")", 1)[1].split()[0]
        return state in ("Z", "X") and len(os.listdir(f"/proc/{pid}/task")) <= 1
    except FileNotFoundError:
        return True


def assert_verified(answer: PlanningResponse) -> None:
    assert answer.success, answer.message
    q = answer.trajectory.positions
    assert np.all(SCENE.robot.within_limits(q))
    assert check_path(SCENE, q, 0.01).min_distance > 0.0


@pytest.fixture(scope="module")
def pool() -> Iterator[PlannerPool]:
    with PlannerPool(SPEC, 2) as p:
        yield p


def test_the_workers_answer_as_the_pipeline_in_this_process(pool):
    assert pool.size == 2 and len(pool.pids()) == 2
    local = PlanningPipeline(SCENE, POLICIES, PipelineConfig())
    assert pool.info.default_policy == local.default_policy == "default"
    assert pool.info.skipped == local.skipped
    assert pool.info.content_hash == SCENE.content_hash and pool.info.robot == "panda"
    for goal in goals(3):
        ours, theirs = pool.plan(request(goal)), local.plan(request(goal))
        assert_verified(ours)
        assert (ours.error_code, ours.policy_used) == (theirs.error_code, theirs.policy_used)
        np.testing.assert_allclose(ours.trajectory.positions, theirs.trajectory.positions)
        assert ours.path_length == pytest.approx(theirs.path_length)


def test_concurrent_requests_are_all_answered_and_verified(pool):
    for answer in answers(in_threads(pool, [request(g) for g in goals(3)] * 3)):
        assert_verified(answer)
    assert pool.busy_pids() == []


def test_request_defaults_reach_every_worker(pool):
    with pytest.raises(ValueError, match="min_position_tolerance"):
        pool.set_request_defaults(position_tolerance=5e-5)
    assert pool.config.position_tolerance == SPEC.config.position_tolerance  # unchanged
    with pytest.raises(ValueError, match="not a request default"):
        pool.set_request_defaults(retries=3)
    before = pool.config
    try:
        config = pool.set_request_defaults(min_position_tolerance=2e-3, position_tolerance=5e-3)
        assert config.min_position_tolerance == 2e-3 == pool.config.min_position_tolerance
        for answer in each_worker_plans(pool, request(position_tolerance=1e-3)):
            assert answer.error_code == errors.INVALID_GOAL_CONSTRAINTS
            assert "0.002 m" in answer.message
    finally:
        pool.set_request_defaults(
            **{f: getattr(before, f) for f in ("min_position_tolerance", "position_tolerance")}
        )
    for answer in each_worker_plans(pool, request(position_tolerance=1e-3)):
        assert_verified(answer)


def test_requests_that_cannot_be_sent_or_wait_long_are_answered(pool):
    workers = pool.pids()
    unsendable = dataclasses.replace(request(), policy=lambda: "default")
    answer = pool.plan(unsendable)
    assert answer.error_code == errors.FAILURE
    assert "cannot be sent to a planner worker" in answer.message
    assert_verified(pool.plan(request(timeout=1e12)))  # beyond a poll's limit: capped
    assert pool.pids() == workers and pool.status().restarts == 0  # no worker harmed


def test_a_worker_killed_mid_request_fails_that_request_and_is_replaced(pool):
    workers = pool.pids()
    restarts = pool.status().restarts
    with stopped(workers):
        threads = in_threads(pool, [request()] * len(workers))
        wait_until(lambda: pool.busy_pids() == workers, "not every worker got a request")
        victim = workers[0]
        os.kill(victim, signal.SIGKILL)
    killed = answers(threads)
    failed = [a for a in killed if not a.success]
    served = [a for a in killed if a.success]
    assert len(failed) == 1 and len(served) == len(workers) - 1
    assert failed[0].error_code == errors.FAILURE and failed[0].trajectory is None
    assert f"planner worker {victim} killed by SIGKILL while planning" in failed[0].message
    assert "replacement" in failed[0].message
    for answer in served:
        assert_verified(answer)
    assert_verified(pool.plan(request()))  # still serving meanwhile
    wait_until(lambda: len(pool.pids()) == pool.size, "no replacement worker")
    assert victim not in pool.pids() and set(workers[1:]) <= set(pool.pids())
    status = pool.status()
    assert status.restarts == restarts + 1 and status.running == pool.size
    assert "killed by SIGKILL" in status.last_failure
    for answer in each_worker_plans(pool, request()):  # the replacement plans too
        assert_verified(answer)


def test_a_worker_dead_while_idle_is_replaced_and_the_request_served(pool):
    victim = pool.pids()[-1]
    os.kill(victim, signal.SIGKILL)
    wait_until(lambda: dead(victim), "the killed worker did not end")
    for answer in answers(in_threads(pool, [request()] * (pool.size + 1))):
        assert_verified(answer)
    wait_until(
        lambda: len(pool.pids()) == pool.size and victim not in pool.pids(),
        "no replacement worker",
    )
    for answer in each_worker_plans(pool, request()):
        assert_verified(answer)


def test_a_hung_worker_is_killed_after_the_timeout_and_margin_then_replaced_and_closing():
    with PlannerPool(SPEC, 1, answer_margin=0.5) as one:
        (worker,) = one.pids()
        with stopped([worker]):
            answer = one.plan(request(timeout=0.5))
        assert answer.error_code == errors.FAILURE
        assert f"planner worker {worker} did not answer within 1 s" in answer.message
        assert "killed" in answer.message
        # Waits for the replacement; a long timeout, so the small margin cannot cut it.
        assert_verified(one.plan(request(timeout=60.0)))
        assert one.pids() != [worker] and one.status().restarts == 1
    closed = one.plan(request())
    assert closed.error_code == errors.FAILURE and "closed" in closed.message
    assert one.pids() == []


def test_a_worker_that_cannot_start_names_the_reason():
    bad = dataclasses.replace(SPEC, scene="no_such_scene")
    with pytest.raises(PlannerPoolError, match="did not start: .*no_such_scene"):
        PlannerPool(bad, 1)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        PlannerPool(SPEC, 0)


def test_replacements_killed_while_they_start_are_retried_until_the_slot_serves():
    """Finding: three replacements killed while starting used to lose the slot for good
    ("1 of 2 planner workers running" forever). Now each failed start is retried."""
    with PlannerPool(SPEC, 2) as two:
        victim = two.pids()[0]
        os.kill(victim, signal.SIGKILL)
        wait_until(lambda: dead(victim), "the killed worker did not end")
        for answer in answers(in_threads(two, [request()] * 2)):  # one finds it dead
            assert_verified(answer)
        killed = []
        for _ in range(4):  # more than the three tries that used to give the slot up
            wait_until(lambda: two.starting_pids(), "no replacement was started")
            (starting,) = two.starting_pids()
            os.kill(starting, signal.SIGKILL)
            killed.append(starting)
            wait_until(lambda s=starting: s not in two.starting_pids(), "still starting")
        status = two.status()
        assert status.failed_starts >= 4 and status.starting == 1, status
        assert f"planner worker {killed[-1]} did not start: killed by SIGKILL" in (
            status.last_failure
        )
        # Requests are served by the worker left meanwhile, then by both again.
        assert_verified(two.plan(request()))
        wait_until(lambda: two.status().running == 2, "the slot never came back")
        assert not set(killed) & set(two.pids()) and two.status().starting == 0
        for answer in each_worker_plans(two, request()):
            assert_verified(answer)


def test_a_pool_whose_replacements_cannot_start_answers_at_once_and_closes_them():
    """With no worker serving and the replacement failing, requests get FAILURE with the
    reason instead of waiting; close() ends the retrying and every process."""
    with PlannerPool(SPEC, 1) as one:
        (worker,) = one.pids()
        one.spec = dataclasses.replace(SPEC, scene="no_such_scene")  # replacements fail
        os.kill(worker, signal.SIGKILL)
        wait_until(lambda: dead(worker), "the killed worker did not end")
        # This request finds the worker dead and waits for its replacement, which fails.
        answer = one.plan(request())
        assert answer.error_code == errors.FAILURE
        assert "none could be started yet" in answer.message, answer.message
        assert "no_such_scene" in answer.message
        assert one.status().failed_starts >= 1
        # Later requests are answered at once while the retries go on.
        assert "none could be started yet" in one.plan(request()).message
        assert one.status().starting == 1
    wait_until(lambda: one.status().starting == 0, "a replacement kept retrying after close")
    assert not one.starting_pids() and one.pids() == []
