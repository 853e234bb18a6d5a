"""The ROS benchmarks behind ``urplanner bench service|replanner``, next to the nodes they run.

:mod:`.service` and :mod:`.replanner` import no ROS themselves: the core CLI registers them
when this package is importable, and they start the nodes, the load generator
(:mod:`.client`) and the probe (:mod:`.rate_probe`) as subprocesses.
"""
