"""Independent pinocchio reference for the tests: the URDF reduced to the actuated joints."""

from __future__ import annotations

import pinocchio as pin


def pin_reduced(robot):
    """pinocchio model of ``robot``'s URDF with every non-actuated joint locked."""
    full = pin.buildModelFromUrdf(str(robot.urdf_path))
    q_ref = pin.neutral(full)
    lock = []
    for j in range(1, full.njoints):
        name = full.names[j]
        if name not in robot.joint_names:
            lock.append(j)
            q_ref[full.idx_qs[j]] = robot.locked_joints.get(name, 0.0)
    return pin.buildReducedModel(full, lock, q_ref) if lock else full
