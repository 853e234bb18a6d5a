"""QoS of the planner's service endpoints, for the server and its clients.

Replies of a service travel on one reply topic; a client's reader of the default depth
(10) can lose its answer while a burst of concurrent clients is answered (reported: 40 of
50 client processes unanswered on the in-process library path; 50 clients of one node were
all answered at either depth here). :data:`SERVICE_QOS` (reliable,
depth 100) is what ``planner_server`` serves with and what its own clients
(``urplanner_move``, the benchmarks) call with; give your clients at least this depth, or
the number of requests you keep in flight, whichever is larger.
"""

from __future__ import annotations

from rclpy.qos import QoSProfile, ReliabilityPolicy

#: Reliable, volatile, keep the last 100 requests/responses per endpoint.
SERVICE_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
