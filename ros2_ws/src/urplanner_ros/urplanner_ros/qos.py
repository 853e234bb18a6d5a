"""QoS of the planner's service endpoints, for the server and its clients.

Replies of a service travel on one reply topic; a client's reader of the default depth
(10) can lose its answer while a burst of concurrent clients is answered (reported: 40 of
50 client processes unanswered on the in-process library path; reproduced in
``tests/ros/test_planner_server.py``: 9 of 50 clients of one node at the default depth got
no answer, 0 of 50 at this one). :data:`SERVICE_QOS` (reliable, depth 100) is what
``planner_server`` serves ``~/plan`` and ``~/update_scene`` with and what its own clients
(``urplanner_move``, the benchmarks) call with; give your clients at least this depth, or
the number of requests you keep in flight, whichever is larger.
"""

from __future__ import annotations

from rclpy.qos import QoSProfile, ReliabilityPolicy

#: Reliable, volatile, keep the last 100 requests/responses per endpoint.
SERVICE_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
