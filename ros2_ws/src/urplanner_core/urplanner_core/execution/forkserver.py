"""Planner workers start from a warm fork server instead of a fresh interpreter.

A spawned worker is a new interpreter that imports torch, numba, toppra, pinocchio and the
planning core before it can build its pipeline: ~5 s here, and on a 2-core machine the
node's own imports, done first, add their ~5 s before the spawn even begins. With
multiprocessing's ``forkserver`` start method the planning modules are imported once, in
a single-threaded server process that :func:`prestart` starts at the top of the node's
import, side by side with the node's own imports; each worker is then a fork of that
server, with every module already loaded, and only builds and warms up its pipeline. A
replacement for a worker that died starts the same way.

The fork server is a plain process of the caller's: it exits when the caller does, also
in the middle of its imports (:mod:`.forkserver_guard`), and starts nothing by itself.
Its preloaded modules start no threads beyond BLAS pools, which re-initialise after a
fork, and the guard's watch, which a fork does not copy.
This module imports nothing heavy, so that :func:`prestart` runs before the rest.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver

#: What the fork server imports before it forks any worker: its owner watch, then the
#: worker's entry point and with it the planning pipeline (torch, numba kernels, toppra,
#: pinocchio, coal).
PRELOAD = (
    "urplanner_core.execution.forkserver_guard",
    "urplanner_core.execution.planner_pool",
)


def context() -> multiprocessing.context.ForkServerContext:
    """The ``forkserver`` context with :data:`PRELOAD` set."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def prestart() -> bool:
    """Start the fork server now (it imports :data:`PRELOAD` while the caller goes on);
    ``False`` in a worker (a child of multiprocessing), which starts none, or where the
    server cannot start now (the first worker then tries again and reports why).

    Calling it is optional: the first worker starts the server otherwise, and its imports
    then come after the caller's instead of beside them. The server never imports the
    caller's ``__main__`` (it is not preloaded), so a script that calls this at import
    does not run again there."""
    if multiprocessing.parent_process() is not None or _preparing_child():
        return False
    context()
    try:
        multiprocessing.forkserver.ensure_running()
    except (OSError, RuntimeError):  # e.g. no socket directory: the first worker says why
        return False
    return True


def _preparing_child() -> bool:
    """Whether this process is a worker still importing its parent's ``__main__``
    (``python -m`` runs a node's module as ``__main__``, and a child imports it again
    before multiprocessing sets its parent; it may start no process then)."""
    return bool(getattr(multiprocessing.current_process(), "_inheriting", False))
