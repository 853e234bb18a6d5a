"""The heap of a long-running planner process (:func:`frozen_heap`)."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Keep the objects alive on entry out of the garbage collector's scans while the block
    runs (``gc.freeze``), as a long-running planner should.

    A process holding torch, numba, pinocchio and OMPL has a large heap; a full collection
    of it stalls the request that triggers it by ~0.2 s on this machine (seen as one
    200 ms timing call in 30). Frozen, collections only scan what requests allocate. The
    heap is unfrozen on exit, so it can be torn down normally.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
