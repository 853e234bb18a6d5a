"""The planner service's worker pool: N processes, each running the whole pipeline.

Planning is GIL-bound (rollouts are many small numpy and torch calls): in one process,
concurrent requests take turns on one core (measured: 8 clients, p50 200 ms against
17.8 ms for one). :class:`PlannerPool` keeps ``workers`` processes (forks of a warm fork server,
:mod:`~urplanner_core.execution.forkserver`), each with its
own warmed-up :class:`~urplanner_core.planning.pipeline.PlanningPipeline` rebuilt from a
:class:`~urplanner_core.execution.planner_process.PipelineSpec` (plain data: scene, robot,
URDF text, policies, config), so concurrent requests use every core and a slow request
holds only its worker. Every answer is the pipeline's own, verified in the worker exactly
as in one process.

:meth:`PlannerPool.plan` is called from any number of threads: a request takes an idle
worker (when all are busy, a worker that finishes goes to the request that has waited
longest, so none starves), sends it the request and the current
request defaults (:meth:`PlannerPool.set_request_defaults`; each worker applies them
before planning, so a change reaches every worker, replacements included) and waits for
the answer or the worker's end. A worker that finishes while requests wait is sent the
longest-waiting one's request by the thread that received its answer, before that thread
reads the answer: the worker does not wait for the waiting thread to be scheduled (with
8 clients on 2 cores that thread waited for the GIL behind the answering thread's response
message, ~1 ms of every ~5 ms plan). A worker that dies mid-request (killed, crashed) or does
not answer within the request's timeout plus ``answer_margin`` (it is then killed) gives
that request a ``FAILURE`` answer saying so; a replacement starts in the background and
the other workers keep serving. A replacement that fails to start is retried for as long as
the pool is open, with a growing back-off (:data:`RETRY_BACKOFF`, up to
:data:`RETRY_BACKOFF_MAX` s), so a slot is never lost for good; :meth:`PlannerPool.status`
says how many are starting and how many starts failed. While no worker is serving and every
slot's last start failed, requests are answered ``FAILURE`` with the reason at once instead
of waiting.

Each worker ignores SIGINT (the parent decides when to stop), and exits when the parent
closes its pipe or dies (also while it is still loading: a thread watches the parent).
"""

from __future__ import annotations

import collections
import math
import os
import pickle
import signal
import threading
import time
import traceback
from concurrent.futures import Future
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess

from urplanner_core.execution import forkserver
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.execution.planner_process import PipelineSpec
from urplanner_core.lifetime import exit_with_parent
from urplanner_core.planning import errors
from urplanner_core.planning.pipeline import (
    REQUEST_DEFAULTS,
    PipelineConfig,
    PlanningRequest,
    PlanningResponse,
    with_request_defaults,
)

#: Seconds past a request's timeout after which a silent worker counts as hung.
ANSWER_MARGIN = 30.0
#: Longest wait (s) for one answer, whatever the request's timeout (a poll's limit).
MAX_WAIT = 1e6
#: Seconds before the first retry of a replacement that failed to start (doubled per try).
RETRY_BACKOFF = 0.5
#: Longest wait (s) between two start attempts of a replacement.
RETRY_BACKOFF_MAX = 30.0
#: Seconds between two looks of a worker at whether its parent is still alive.
PARENT_POLL = 0.5
#: Seconds a stopping worker gets to exit before it is killed.
STOP_GRACE = 5.0
#: Seconds the idle workers get, together, to exit when the pool closes (then killed: a
#: loaded machine can take seconds to tear a worker's interpreter down).
CLOSE_GRACE = 1.0


def default_workers() -> int:
    """One worker per CPU core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class PlannerPoolError(RuntimeError):
    """A worker could not be started (the message says why)."""


@dataclass(frozen=True)
class WorkerInfo:
    """What a worker loaded, reported once it is ready.

    Attributes:
        default_policy: the policy picked for the scene, ``None`` for the fallback alone.
        skipped: policy name → why it is not used.
        for_other_scenes: skipped policies that belong to another robot or workcell.
        content_hash: the worker scene's :attr:`~urplanner_core.scene.scene.Scene.content_hash`.
        robot: the worker robot's name.
        warm_up: seconds the warm-up took.
        notes: why a usable policy's stage evidence or demonstrations are not used (one
            line each; the chain's order, no demos stage).
    """

    default_policy: str | None
    skipped: dict[str, str]
    for_other_scenes: frozenset[str]
    content_hash: str
    robot: str
    warm_up: float
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class PoolStatus:
    """A snapshot of the pool (for diagnostics).

    Attributes:
        size: workers asked for.
        running: workers serving (idle or planning).
        busy: workers planning a request.
        waiting: requests waiting for a free worker.
        restarts: replacement workers started so far.
        last_failure: the latest worker failure ("" if none).
        starting: replacements starting or waiting to retry a failed start.
        failed_starts: replacement starts that failed so far.
    """

    size: int
    running: int
    busy: int
    waiting: int
    restarts: int
    last_failure: str
    starting: int = 0
    failed_starts: int = 0


def _request_defaults(config: PipelineConfig) -> tuple[tuple[str, float], ...]:
    return tuple((name, getattr(config, name)) for name in REQUEST_DEFAULTS)


def _serve(conn: Connection, spec: PipelineSpec, owner: int) -> None:
    """The worker: build the pipeline, report ready, answer requests until told to stop;
    it exits when ``owner``, the pool's process, is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(owner, PARENT_POLL)
    try:
        t0 = time.perf_counter()
        pipeline = spec.build()
        warm = time.perf_counter() - t0
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    scene = pipeline.scene
    conn.send(
        (
            "ready",
            WorkerInfo(
                pipeline.default_policy,
                dict(pipeline.skipped),
                frozenset(pipeline.for_other_scenes),
                scene.content_hash,
                scene.robot.name,
                warm,
                tuple(
                    [f"policy {n}: stage evidence not used: {w}"
                     for n, w in pipeline.evidence_notes.items()]
                    + [f"policy {n}: demonstrations not used: {w}"
                       for n, w in pipeline.demos_notes.items()]
                ),
            ),
        )
    )
    applied = _request_defaults(pipeline.config)
    with frozen_heap():
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):  # the parent closed the pipe or died
                return
            if message is None:
                return
            request, defaults = message
            try:
                if defaults != applied:
                    pipeline.set_request_defaults(**dict(defaults))
                    applied = defaults
                reply = ("ok", pipeline.plan(request))
            except Exception:  # answer and keep serving, as the node does
                reply = ("error", traceback.format_exc(limit=8))
            conn.send(reply)


def _send(worker: _Worker, message: bytes) -> bool:
    """Send a request's ``message`` to ``worker``; ``False`` when its end of the pipe is
    closed (it died)."""
    try:
        worker.conn.send_bytes(message)
    except OSError:
        return False
    return True


class _Worker:
    """One worker process and the parent's end of its pipe."""

    def __init__(self, ctx: BaseContext, spec: PipelineSpec) -> None:
        self.conn, child = ctx.Pipe()
        self.process: BaseProcess = ctx.Process(
            target=_serve,
            args=(child, spec, os.getpid()),
            name="urplanner_planner",
            daemon=True,
        )
        self.process.start()
        child.close()
        self.pid: int = self.process.pid

    def ready(self) -> WorkerInfo:
        """Wait until the worker has loaded everything; :class:`PlannerPoolError` if not."""
        if self.conn in wait([self.conn, self.process.sentinel]):
            try:
                kind, payload = self.conn.recv()
            except (EOFError, OSError):
                kind, payload = "error", self.end()
            if kind == "ready":
                return payload
        else:
            payload = self.end()
        self.kill()
        raise PlannerPoolError(f"planner worker {self.pid} did not start: {payload}")

    def end(self) -> str:
        """How the process ended, in words (it is waited for briefly)."""
        self.process.join(STOP_GRACE)
        code = self.process.exitcode
        if code is None:
            return "still running"
        if code < 0:
            try:
                return f"killed by {signal.Signals(-code).name}"
            except ValueError:
                return f"killed by signal {-code}"
        return f"exited with status {code}"

    def kill(self) -> None:
        """Kill the process and close the pipe."""
        if self.process.is_alive():
            self.process.kill()
        self.process.join(STOP_GRACE)
        self.conn.close()

    def ask_to_stop(self) -> None:
        """Tell the process to exit (it finishes what it is doing first)."""
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass

    def stop(self) -> None:
        """Ask the process to exit (killed after :data:`STOP_GRACE` s)."""
        self.ask_to_stop()
        self.process.join(STOP_GRACE)
        self.kill()


#: A worker handed to a waiting request, and whether that request was sent to it.
_Handed = tuple[_Worker, bool]


class PlannerPool:
    """``workers`` planner processes serving :meth:`plan` from many threads.

    Args:
        spec: what each worker builds its pipeline from.
        workers: number of processes (>= 1).
        answer_margin: a worker silent for the request's timeout plus this (s) is killed
            and replaced; the request is answered ``FAILURE``.

    The constructor starts the workers side by side and waits until each has loaded the
    scene and the policies and warmed up (:class:`PlannerPoolError` if one fails), so the
    first requests are not slowed by start-up. :attr:`info` reports what they loaded.
    With ``wait=False`` it returns once they are spawned, so the caller can do its own
    start-up meanwhile; :meth:`wait_ready` then waits for them (``close()`` ends them).
    """

    def __init__(
        self,
        spec: PipelineSpec,
        workers: int,
        answer_margin: float = ANSWER_MARGIN,
        wait: bool = True,
    ) -> None:
        if workers < 1:
            raise ValueError(f"PlannerPool: workers must be >= 1, got {workers}")
        if not answer_margin > 0:
            raise ValueError(f"PlannerPool: answer_margin must be > 0, got {answer_margin}")
        self.spec = spec
        self.size = workers
        self.answer_margin = float(answer_margin)
        self._ctx = forkserver.context()  # warm forks (urplanner_core.execution.forkserver)
        self._config = spec.config
        self._lock = threading.Lock()
        # Idle workers, the most recently busy last: a request takes that one, whose caches
        # still hold the pipeline's code and data.
        self._free: collections.deque[_Worker] = collections.deque()
        # Requests waiting for a worker, in arrival order, with their message: each gets a
        # worker and whether the message was sent to it (None: give up).
        self._waiters: collections.deque[tuple[Future[_Handed | None], bytes]] = (
            collections.deque()
        )
        self._busy: dict[int, _Worker] = {}
        self._live: dict[int, _Worker] = {}  # idle or busy
        self._starting: dict[int, _Worker | None] = {}  # replacement thread id → its worker
        self._failing = 0  # replacements whose last start failed (waiting to retry)
        self._failed_starts = 0
        self._stop = threading.Event()  # set by close(): replacements stop retrying
        self._restarts = 0
        self._last_failure = ""
        self._closed = False
        self._pending: list[_Worker] = []
        try:
            for _ in range(workers):
                self._pending.append(_Worker(self._ctx, spec))
        except BaseException:
            self._kill_pending()
            raise
        if wait:
            self.wait_ready()

    def wait_ready(self) -> PlannerPool:
        """Wait until every spawned worker is ready (:class:`PlannerPoolError`, every one
        killed, if one fails); returns the pool."""
        started = self._pending
        try:
            infos = [worker.ready() for worker in started]
        except BaseException:
            self._kill_pending()
            raise
        self.info: WorkerInfo = infos[0]
        with self._lock:
            self._pending = []
            for worker in started:
                self._live[worker.pid] = worker
                self._free.append(worker)
        return self

    def _kill_pending(self) -> None:
        pending, self._pending = self._pending, []
        for worker in pending:
            worker.kill()

    # -- request defaults --------------------------------------------------------------

    @property
    def config(self) -> PipelineConfig:
        """The settings the next request is planned with."""
        return self._config

    def set_request_defaults(self, **values: float) -> PipelineConfig:
        """Replace some of the :data:`~urplanner_core.planning.pipeline.REQUEST_DEFAULTS`
        (``ValueError`` as :meth:`PlanningPipeline.set_request_defaults`, nothing changed);
        every request from now on is planned with them, in whichever worker. Returns the
        new config."""
        with self._lock:
            self._config = with_request_defaults(self._config, **values)
            return self._config

    # -- planning ----------------------------------------------------------------------

    def plan(self, request: PlanningRequest) -> PlanningResponse:
        """Answer one request in the next free worker (see the module docs); never raises
        for a worker's failure: the answer says ``FAILURE`` and why."""
        t0 = time.perf_counter()
        config = self._config
        try:
            message = pickle.dumps((request, _request_defaults(config)))
        except Exception as exc:  # nothing sent: no worker involved
            return self._failure(t0, f"the request cannot be sent to a planner worker: {exc!r}")
        worker = self._take(message)
        if worker is None:
            return self._failure(t0, self._unavailable())
        timeout = request.timeout
        if not (math.isfinite(timeout) and timeout > 0):
            timeout = config.timeout
        limit = min(timeout + self.answer_margin, MAX_WAIT)
        data, why = None, ""
        try:
            ready = wait([worker.conn, worker.process.sentinel], limit)
            if worker.conn in ready:
                data = worker.conn.recv_bytes()
            elif not ready:
                why = (
                    f"planner worker {worker.pid} did not answer within {limit:g} s (timeout "
                    f"{timeout:g} s + {self.answer_margin:g} s) and was killed"
                )
        except (EOFError, OSError):  # the worker's end of the pipe closed: it died
            pass
        except BaseException:  # an interrupt: do not leave the worker checked out
            self._retire(worker, f"planner worker {worker.pid}: its request was interrupted")
            raise
        if data is None:
            why = why or f"planner worker {worker.pid} {worker.end()} while planning this request"
            replacing = self._retire(worker, why)
            return self._failure(
                t0,
                f"{why}: the request was not planned"
                + ("; a replacement worker is starting" if replacing else ""),
            )
        # The whole answer is in: the worker waits for its next request (module docs).
        self._offer(worker)
        try:
            kind, payload = pickle.loads(data)
        except Exception as exc:  # an unreadable answer: this request fails, the worker serves on
            return self._failure(
                t0, f"the answer of planner worker {worker.pid} could not be read: {exc!r}"
            )
        if kind == "ok":
            return payload
        return self._failure(t0, f"internal error in planner worker {worker.pid}: {payload}")

    def _take(self, message: bytes) -> _Worker | None:
        """A live worker that has been sent ``message``: a free one, else the next one to
        finish goes to the request that has waited longest (sent the message by the thread
        that frees it, :meth:`_offer`). ``None`` when the pool cannot serve (closed, or no
        worker left)."""
        while True:
            with self._lock:
                if self._closed or self._cannot_serve():
                    return None
                slot: Future[_Handed | None] | None = None
                if self._free:
                    worker = self._free.pop()
                    self._busy[worker.pid] = worker
                else:
                    slot = Future()
                    self._waiters.append((slot, message))
            if slot is not None:
                handed = slot.result()
                if handed is None:
                    return None
                worker, sent = handed
            else:
                sent = worker.process.is_alive() and _send(worker, message)
            if sent:
                return worker
            # Its end of the pipe is closed: it died before this request.
            self._retire(worker, f"planner worker {worker.pid} {worker.end()} while idle")

    def _cannot_serve(self) -> bool:
        """No worker serves and every replacement's last start failed (lock held)."""
        return not self._live and self._failing >= len(self._starting) > 0

    def _offer(self, worker: _Worker) -> None:
        """A worker is free: sent the longest-waiting request's message and handed to it,
        else idle (stopped if the pool is closed)."""
        slot = None
        with self._lock:
            closed = self._closed
            if closed:
                self._busy.pop(worker.pid, None)
                self._live.pop(worker.pid, None)
            elif self._waiters:
                slot, message = self._waiters.popleft()
                self._busy[worker.pid] = worker  # planning that request from now on
            else:
                self._busy.pop(worker.pid, None)
                self._free.append(worker)
        if closed:
            worker.stop()
        elif slot is not None:
            slot.set_result((worker, _send(worker, message)))

    def _wake_waiters(self) -> None:
        """Answer every waiting request ``None`` (the pool cannot serve them)."""
        with self._lock:
            waiters = list(self._waiters)
            self._waiters.clear()
        for slot, _ in waiters:
            slot.set_result(None)

    def _retire(self, worker: _Worker, why: str) -> bool:
        """Kill a failed worker and start its replacement in the background (``False``:
        the pool is closed, none is started)."""
        worker.kill()
        with self._lock:
            self._busy.pop(worker.pid, None)
            self._live.pop(worker.pid, None)
            self._last_failure = why
            if self._closed:
                return False
            self._restarts += 1
        threading.Thread(target=self._replace, name="urplanner_pool_restart", daemon=True).start()
        return True

    def _replace(self) -> None:
        """Start a replacement, retrying with a growing back-off until it serves or the
        pool closes (module docs)."""
        me = threading.get_ident()
        with self._lock:
            self._starting[me] = None
        backoff, failed = RETRY_BACKOFF, False
        try:
            while not self._stop.is_set():
                try:
                    worker = _Worker(self._ctx, self.spec)
                    with self._lock:
                        self._starting[me] = worker
                    if self._stop.is_set():  # closed while it was spawned
                        worker.kill()
                        return
                    worker.ready()
                except (PlannerPoolError, OSError) as exc:
                    with self._lock:
                        self._last_failure = str(exc)
                        self._failed_starts += 1
                        self._starting[me] = None
                        if not failed:
                            failed = True
                            self._failing += 1
                        none_can = self._cannot_serve()
                    if none_can:
                        self._wake_waiters()
                    if self._stop.wait(backoff):
                        return
                    backoff = min(2.0 * backoff, RETRY_BACKOFF_MAX)
                    continue
                with self._lock:
                    if not self._closed:
                        self._live[worker.pid] = worker
                self._offer(worker)
                return
        finally:
            with self._lock:
                self._starting.pop(me, None)
                if failed:
                    self._failing -= 1

    def _unavailable(self) -> str:
        with self._lock:
            if self._closed:
                return "the planner pool is closed"
            return (
                f"no planner worker is running and none could be started yet (last failure: "
                f"{self._last_failure}); retrying in the background"
            )

    def _failure(self, t0: float, message: str) -> PlanningResponse:
        return PlanningResponse(errors.FAILURE, message, planning_time=time.perf_counter() - t0)

    # -- state and shutdown ------------------------------------------------------------

    def pids(self) -> list[int]:
        """Process ids of the workers serving (idle or planning; not those starting)."""
        with self._lock:
            return sorted(self._live)

    def starting_pids(self) -> list[int]:
        """Process ids of replacement workers started but not serving yet."""
        with self._lock:
            return sorted(w.pid for w in self._starting.values() if w is not None)

    def busy_pids(self) -> list[int]:
        """Process ids of the workers planning a request now."""
        with self._lock:
            return sorted(self._busy)

    def status(self) -> PoolStatus:
        """Workers running and busy, requests waiting, replacements, the latest failure."""
        with self._lock:
            return PoolStatus(
                self.size,
                len(self._live),
                len(self._busy),
                len(self._waiters),
                self._restarts,
                self._last_failure,
                len(self._starting),
                self._failed_starts,
            )

    def close(self) -> None:
        """Stop every worker: idle ones exit, busy ones and replacements still starting are
        killed (their requests are answered ``FAILURE``); later requests are answered
        ``FAILURE`` at once."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            busy = list(self._busy.values())
            free = list(self._free)
            self._free.clear()
            starting = [w for w in self._starting.values() if w is not None]
        self._kill_pending()
        self._wake_waiters()
        for worker in busy + starting:
            if worker.process.is_alive():
                worker.process.kill()
        for worker in free:  # all at once: each takes a moment to exit
            worker.ask_to_stop()
        end = time.monotonic() + CLOSE_GRACE
        for worker in free:  # nothing of a worker's needs saving: killed if slow to exit
            worker.process.join(max(0.0, end - time.monotonic()))
            worker.kill()
            with self._lock:
                self._live.pop(worker.pid, None)

    def __enter__(self) -> PlannerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
