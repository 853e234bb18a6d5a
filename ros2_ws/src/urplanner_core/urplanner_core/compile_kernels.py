"""Compile the planner's numba kernels into their on-disk cache, once, in one process.

The kernels (``cache=True``) compile on their first call in a fresh checkout, ~40 s on
this 2-core machine. Left to the first request, every process that starts before the
cache is written compiles them again: a test run's workers and the planner pools they
start, four to six processes at once on two cores. ``make setup`` runs this module once
instead (``python -m urplanner_core.compile_kernels``): it builds the default scene's
pipeline with the shipped policies and runs its :meth:`warm_up`, which calls every kernel
a request uses. With the cache in place it takes a few seconds.
"""

from __future__ import annotations

import sys
import time

from urplanner_core.planning.config import PipelineConfig
from urplanner_core.planning.pipeline import PlanningPipeline
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene


def main(argv: list[str] | None = None) -> int:
    """Warm the default pipeline (see the module docstring); 0 on success."""
    if argv:
        print("usage: python -m urplanner_core.compile_kernels", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    pipeline = PlanningPipeline(
        load_scene("default"), models_dir() / "policies", PipelineConfig(fallback=False)
    )
    pipeline.warm_up()
    seconds = time.perf_counter() - t0
    print(f"compile_kernels: the planner's kernels are compiled ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
