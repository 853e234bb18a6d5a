"""Procedural workcell families: ``urplanner scene generate --family F --seed S``.

A family is a distribution of cells, not one cell (as MotionBenchMaker's problem families
are): a function of a seed that draws the furniture's dimensions and placement, the target
region inside the cell's free space and the start configuration, all from
``numpy.random.default_rng(seed)``. The families are modelled on cells people build for an
arm: a shelf bay reached from the side, bins under an overhead obstruction, a wall or
fixture between start and goal, a bookshelf with objects, a tote or carton, a cage open on
one side, a pick under a table (:data:`FAMILIES`; ``models/scenes/README.md`` lists what each
one randomizes and the ranges).

Every generated cell passes what ``urplanner scene check`` checks, and more
(:func:`cell_problem`): it loads (the obstacles inside the workspace bound, the start
clear of the obstacles expanded by a_r + a_o), the planner service accepts the *whole*
target region (its centre, 8 corners and the 2000 goals ``scene check`` draws), the start
keeps :data:`START_CLEARANCE` beyond a_r + a_o and its TCP stays :data:`START_GAP` away
from the region, and each of the region's 25 sub-area-centre goals has a collision-free
IK solution (:func:`unreachable_goals`). A draw that fails is drawn again from the same
generator (so the result is still a function of the seed), at most :data:`MAX_DRAWS`
times.

Scenes use the Panda at the world origin, a_o = 0.05 m and the shipped scenes'
tolerances. The scene format has no field for provenance, so the family and seed are the
scene's name (``tote_0007``) and the header comment of the written file, with what was
drawn. Values are rounded to the millimetre (joint angles to the milliradian) before any
check, so the file holds exactly the cell that was checked, and the same seed gives the
same bytes.
"""

from __future__ import annotations

import difflib
import textwrap
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache

import numpy as np
import yaml

from urplanner_core.geometry.boxes import matrix_to_quat_xyzw
from urplanner_core.geometry.pose import rotvec_of
from urplanner_core.geometry.slab import segment_box_overlap
from urplanner_core.robot.chain import joint_poses
from urplanner_core.robot.model import RobotModel, load_robot
from urplanner_core.scene.moveit import CHECK_SAMPLES, CHECK_SEED, region_report
from urplanner_core.scene.scene import (
    Scene,
    SceneError,
    check_scene_semantics,
    scene_from_dict,
    start_collision,
)

__all__ = [
    "FAMILIES",
    "Draw",
    "Family",
    "GeneratedCell",
    "cell_problem",
    "family_names",
    "generate",
    "unreachable_goals",
]

#: The robot of every generated cell (as the shipped designed scenes and MotionBenchMaker's
#: ``*_panda`` problems).
ROBOT = "panda"
#: a_o of every generated cell: the paper's 5 cm, as the shipped designed scenes.
SAFETY_OFFSET = 0.05
#: Training tolerances of the shipped designed scenes (m, rad).
TOLERANCES = {"position": 0.02, "orientation": 0.1}
#: Draws of a family tried for one seed before :func:`generate` gives up.
MAX_DRAWS = 25
#: Start candidates tried per draw (the nominal start, then ever wider jitters of it).
START_TRIES = 60
#: Clearance (m) the start keeps beyond a_r + a_o from every obstacle.
START_CLEARANCE = 0.02
#: Least distance (m) of the start's TCP from the target region (a cell is a motion
#: problem, not a start already at the goal).
START_GAP = 0.15
#: Panda "ready" configuration (MotionBenchMaker's start; TCP 0.31 m in front, 0.49 m up).
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: Distance (m) the hand's cross segment lies behind the TCP (panda_hand z = 0.02 + the
#: 0.1034 m TCP offset), and half its length: what must fit where the hand goes.
HAND_BEHIND = 0.083
HAND_HALF = 0.06
#: The reachability check (:func:`unreachable_goals`): the target region's
#: ``per_axis``² sub-area centres (the shipped scenes' 25 evaluation goals) ...
IK_GOALS_PER_AXIS = 5
#: ... each needs a configuration within the limits, clear of the expanded obstacles, that
#: puts the TCP on it (damped least squares from this many seeds per goal, the start among
#: them, for at most this many iterations; a seed that converges into a collision is
#: replaced by a fresh one).
IK_SEEDS = 16
IK_ITERS = 200


# --- geometry helpers -------------------------------------------------------------------


def _r3(values: object) -> list[float]:
    """Rounded to the millimetre, as plain floats (-0.0 as 0.0)."""
    return [float(v) + 0.0 for v in np.round(np.asarray(values, dtype=float), 3)]


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat(rot: np.ndarray) -> list[float]:
    """A rotation as a rounded x y z w quaternion (within the loader's 1e-3 of unit)."""
    return [float(v) + 0.0 for v in np.round(matrix_to_quat_xyzw(rot), 7)]


@dataclass(frozen=True)
class _Frame:
    """A piece of furniture's frame: ``origin`` (world) and ``yaw`` about world z. Local x
    points away from the robot (into the furniture), y to the left, z up."""

    origin: np.ndarray
    yaw: float

    @property
    def rot(self) -> np.ndarray:
        return _rz(self.yaw)

    def world(self, local: object) -> np.ndarray:
        return self.origin + self.rot @ np.asarray(local, dtype=float)


def _bearing_frame(bearing: float, distance: float, z: float, turn: float) -> _Frame:
    """A frame at ``distance`` from the robot base along ``bearing`` (rad, about z from x),
    at height ``z``, its x axis turned ``turn`` from the bearing (0: facing the robot)."""
    origin = np.array([distance * np.cos(bearing), distance * np.sin(bearing), z])
    return _Frame(origin, bearing + turn)


class _Cell:
    """The obstacles and drawn parameters of one draw, rounded as they are added."""

    def __init__(self) -> None:
        self.boxes: list[dict[str, object]] = []
        self.params: dict[str, object] = {}

    def box(
        self,
        name: str,
        frame: _Frame,
        center: object,
        size: object,
        rot: np.ndarray | None = None,
    ) -> None:
        """A box with ``center`` and full ``size`` in ``frame`` (turned by ``rot`` there)."""
        world_rot = frame.rot if rot is None else frame.rot @ rot
        entry: dict[str, object] = {
            "name": name,
            "center": _r3(frame.world(center)),
            "size": _r3(size),
        }
        if not np.allclose(world_rot, np.eye(3)):
            entry["orientation"] = _quat(world_rot)
        self.boxes.append(entry)

    def draw(self, name: str, value: float, digits: int = 3) -> float:
        """Record a drawn number (rounded) and return it rounded."""
        rounded = float(np.round(value, digits)) + 0.0
        self.params[name] = rounded
        return rounded


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _approach_rotation(frame: _Frame, tilt: float) -> np.ndarray:
    """Goal TCP rotation for a grasp approached along the frame's x axis.

    ``tilt`` 0: the TCP points down, 90° (pi/2): it points horizontally along local x
    (a side grasp, the hand's x axis down, as MotionBenchMaker's side grasps); between:
    pointing down into the furniture. The fingers open along local y (horizontal)."""
    u, lateral, up = frame.rot[:, 0], frame.rot[:, 1], np.array([0.0, 0.0, 1.0])
    z_axis = np.sin(tilt) * u - np.cos(tilt) * up
    y_axis = lateral
    x_axis = np.cross(y_axis, z_axis)
    return np.column_stack([x_axis, y_axis, z_axis])


def _down_rotation(yaw: float) -> np.ndarray:
    """TCP pointing down (``[1, 0, 0, 0]``) turned ``yaw`` about world z."""
    return _rz(yaw) @ np.diag([1.0, -1.0, -1.0])


def _fit_region(
    rng: np.random.Generator,
    frame: _Frame,
    lo: object,
    hi: object,
    size_xy: tuple[float, float],
    size_z: float,
) -> tuple[list[float], list[float]] | None:
    """A target region (world-axis box) inside the local box ``lo``–``hi`` of ``frame``.

    Draws x and y extents from ``size_xy`` (shrunk until the world-aligned box, turned into
    the frame, fits), the z extent up to ``size_z``, and the centre uniformly where the box
    fits. ``None`` if the local box is empty."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if np.any(hi < lo):
        return None
    # Flat (as the shipped regions) half the time, else 2 cm or more high where it fits.
    high = _u(rng, 0.02, max(0.02, size_z)) if rng.random() < 0.5 else 0.0
    half = np.array([_u(rng, *size_xy), _u(rng, *size_xy), high]) / 2.0
    c, s = abs(np.cos(frame.yaw)), abs(np.sin(frame.yaw))
    room = (hi - lo) / 2.0
    for _ in range(30):
        # The local extents of a world-aligned box of half extents ``half``.
        local = np.array([c * half[0] + s * half[1], s * half[0] + c * half[1], half[2]])
        if np.all(local <= room):
            break
        half = half * np.where(local > room, 0.8, 1.0)
    else:
        return None
    half = np.minimum(half, np.floor(half * 1000.0) / 1000.0)  # rounding keeps it inside
    local_centre = lo + local + rng.random(3) * (hi - lo - 2.0 * local)
    return _r3(frame.world(local_centre)), _r3(2.0 * half)


# --- the families -----------------------------------------------------------------------


@dataclass(frozen=True)
class Draw:
    """One draw of a family: everything of the scene but its start.

    Attributes:
        cell: the obstacles (scene-format mappings, rounded) and the drawn parameters.
        region_center, region_size: the target region (world frame, rounded).
        region_rotation: ``(3, 3)`` goal TCP orientation.
        orientation_range: roll/pitch/yaw half-ranges of the goal orientation (rad).
        nominal_start: ``(dof,)`` the configuration the start is searched around.
        description: one line describing the cell.
    """

    cell: _Cell
    region_center: list[float]
    region_size: list[float]
    region_rotation: np.ndarray
    orientation_range: list[float]
    nominal_start: np.ndarray
    description: str


def _work_table(cell: _Cell, rng: np.random.Generator, footprint: np.ndarray) -> None:
    """The table the robot is bolted to, its top at z = 0 (as the shipped scenes'), large
    enough for the robot and ``footprint (N, 2)`` (world x y of what stands on it)."""
    pad = _u(rng, 0.05, 0.15)
    lo = np.minimum(footprint.min(axis=0) - pad, [-_u(rng, 0.25, 0.4), -_u(rng, 0.4, 0.6)])
    hi = np.maximum(footprint.max(axis=0) + pad, [_u(rng, 0.5, 0.7), _u(rng, 0.4, 0.6)])
    thickness = cell.draw("table_thickness", _u(rng, 0.03, 0.06))
    origin = _Frame(np.zeros(3), 0.0)
    centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, -thickness / 2.0]
    cell.box("table", origin, centre, [hi[0] - lo[0], hi[1] - lo[1], thickness])


def _pedestal(
    cell: _Cell, rng: np.random.Generator, height: float, sides: tuple[float, float]
) -> float:
    """A pedestal the robot stands on, ``height`` above the floor, its side drawn from
    ``sides``; returns how far (m) its corners reach from the base axis."""
    side = cell.draw("pedestal_side", _u(rng, *sides))
    origin = _Frame(np.zeros(3), 0.0)
    cell.box("pedestal", origin, [0.0, 0.0, -height / 2.0], [side, side, height])
    return side / np.sqrt(2.0)


def _corners(frame: _Frame, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    local = np.array([[x0, y0, 0.0], [x0, y1, 0.0], [x1, y0, 0.0], [x1, y1, 0.0]])
    return (local @ frame.rot.T + frame.origin)[:, :2]


def _ready(q1: float) -> np.ndarray:
    q = READY.copy()
    q[0] = q1
    return q


def _shelf_stack(
    rng: np.random.Generator, floor: float, target_low: float, target_pitch: float
) -> tuple[list[float], int]:
    """Board top heights (world z) of a shelf standing on ``floor``: a plinth (0.05 m or
    more) and equal bays of 0.25–0.45 m below the target bay (whose bottom board's top is
    at ``target_low``, its pitch ``target_pitch``), then 0–2 bays of 0.25–0.45 m above.
    Returns the heights and the index of the target bay's bottom board."""
    below = target_low - floor - _u(rng, 0.05, 0.12)
    boards: list[float] = []
    if below >= 0.25:
        count = max(1, round(below / 0.35))
        pitch = min(max(below / count, 0.25), 0.45)
        boards = [target_low - (count - i) * pitch for i in range(count)]
    target = len(boards)
    boards.append(target_low)
    boards.append(target_low + target_pitch)
    for _ in range(int(rng.integers(0, 3))):
        boards.append(boards[-1] + _u(rng, 0.25, 0.45))
    return boards, target


def _shelf_unit(
    cell: _Cell,
    frame: _Frame,
    name: str,
    width: float,
    depth: float,
    boards: list[float],
    board_t: float,
    side_t: float,
    back_t: float,
    floor: float,
) -> None:
    """Boards (their tops at ``boards``, world z), two side panels and a back panel of a
    shelf whose open front is the frame's y–z plane."""
    top = boards[-1]
    inner = width - 2.0 * side_t
    for i, z in enumerate(boards):
        cell.box(
            f"{name}_board{i}",
            frame,
            [depth / 2.0, 0.0, z - board_t / 2.0 - floor],
            [depth, inner, board_t],
        )
    height = top - floor
    for side, label in ((1.0, "left"), (-1.0, "right")):
        cell.box(
            f"{name}_{label}",
            frame,
            [depth / 2.0, side * (width - side_t) / 2.0, height / 2.0],
            [depth, side_t, height],
        )
    cell.box(
        f"{name}_back", frame, [depth + back_t / 2.0, 0.0, height / 2.0], [back_t, width, height]
    )


def shelf_bay(rng: np.random.Generator, margin: float) -> Draw | None:
    """A shelving unit standing beside the robot (40–95° to its left or right, open toward
    it); the target region is a side grasp inside one bay, the hand horizontal."""
    cell = _Cell()
    mount = cell.draw("pedestal_height", _u(rng, 0.6, 0.9))
    corner = _pedestal(cell, rng, mount, (0.4, 0.6))
    side = 1.0 if rng.random() < 0.5 else -1.0
    bearing = cell.draw("bearing", side * _u(rng, 0.7, 1.65))
    distance = cell.draw("front_distance", _u(rng, max(0.45, corner + 0.08), 0.62))
    width = cell.draw("width", _u(rng, 0.6, 1.0))
    depth = cell.draw("depth", _u(rng, 0.3, 0.45))
    board_t = cell.draw("board_thickness", _u(rng, 0.015, 0.03))
    side_t = cell.draw("side_thickness", _u(rng, 0.015, 0.025))
    back_t = cell.draw("back_thickness", _u(rng, 0.005, 0.015))
    pitch = cell.draw("bay_pitch", _u(rng, 0.32, 0.45))
    low = cell.draw("bay_bottom", _u(rng, -0.12, 0.3))
    frame = _bearing_frame(bearing, distance, -mount, _u(rng, -0.15, 0.15))
    boards, target = _shelf_stack(rng, -mount, low, pitch)
    boards = [float(np.round(z, 3)) for z in boards]
    _shelf_unit(cell, frame, "shelf", width, depth, boards, board_t, side_t, back_t, -mount)
    z_lo = boards[target] + margin + 0.005
    z_hi = boards[target + 1] - board_t - margin - 0.005
    x_hi = min(0.12, depth - margin - 0.01)
    y_hi = width / 2.0 - side_t - margin - 0.01
    fit = _fit_region(
        rng, frame, [-0.03, -y_hi, z_lo + mount], [x_hi, y_hi, z_hi + mount], (0.04, 0.2), 0.04
    )
    if fit is None:
        return None
    centre, size = fit
    yaw_range = cell.draw("yaw_range", _u(rng, 0.0, 0.2))
    q1 = bearing - side * _u(rng, 0.5, 1.2)
    return Draw(
        cell,
        centre,
        size,
        _approach_rotation(frame, np.pi / 2),
        [0.0, 0.0, yaw_range],
        _ready(q1),
        f"a {width:.2f} m wide shelf {np.degrees(abs(bearing)):.0f} deg to the robot's "
        f"{'left' if side > 0 else 'right'}, {len(boards) - 1} bays; side grasp in bay "
        f"{target + 1} ({pitch:.2f} m pitch)",
    )


def _open_box(
    cell: _Cell,
    frame: _Frame,
    name: str,
    length: float,
    width: float,
    height: float,
    wall: float,
    floor_t: float,
) -> None:
    """A tote or bin standing on z = 0 of ``frame``: a floor and four walls."""
    cell.box(f"{name}_floor", frame, [0.0, 0.0, floor_t / 2.0], [length, width, floor_t])
    for sign, label in ((1.0, "far"), (-1.0, "near")):
        cell.box(
            f"{name}_{label}",
            frame,
            [sign * (length - wall) / 2.0, 0.0, height / 2.0],
            [wall, width, height],
        )
    inner = length - 2.0 * wall
    for sign, label in ((1.0, "left"), (-1.0, "right")):
        cell.box(
            f"{name}_{label}",
            frame,
            [0.0, sign * (width - wall) / 2.0, height / 2.0],
            [inner, wall, height],
        )


def _box_region(
    rng: np.random.Generator,
    frame: _Frame,
    margin: float,
    length: float,
    width: float,
    height: float,
    wall: float,
    floor_t: float,
    size_xy: tuple[float, float],
) -> tuple[list[float], list[float]] | None:
    """A TCP-down region above a tote's floor, inside its walls. Where the free interior
    leaves the hand room (its cross segment, turned any way, clear of the walls' margins)
    the region may lie deep in the box; otherwise it lies just high enough that the hand
    passes above the walls' margin (a pre-grasp above the rim)."""
    free = np.array([length, width]) / 2.0 - wall - margin - 0.005
    if np.any(free <= 0.0):
        return None
    deep = bool(np.all(free >= HAND_HALF + 0.03 + size_xy[0] / 2.0))
    z_lo = floor_t + margin + 0.01
    if not deep:
        z_lo = max(z_lo, height + margin - HAND_BEHIND + 0.01)
    z_hi = z_lo + 0.08
    room = free - HAND_HALF - 0.02 if deep else free
    return _fit_region(
        rng, frame, [-room[0], -room[1], z_lo], [room[0], room[1], z_hi], size_xy, 0.05
    )


def tote(rng: np.random.Generator, margin: float) -> Draw | None:
    """A tote (or a carton with its four flaps open) on the table in front of the robot;
    the target region is a top-down grasp above its floor."""
    cell = _Cell()
    bearing = cell.draw("bearing", _u(rng, -0.8, 0.8))
    turn = cell.draw("turn", _u(rng, -0.5, 0.5))
    length = cell.draw("length", _u(rng, 0.35, 0.6))
    width = cell.draw("width", _u(rng, 0.3, min(length, 0.45)))
    # Its near wall 0.2 m or more from the base axis, its centre 0.45-0.65 m.
    distance = cell.draw("distance", _u(rng, max(0.45, 0.2 + length / 2.0), 0.65))
    height = cell.draw("wall_height", _u(rng, 0.1, 0.25))
    carton = bool(rng.random() < 0.4)
    wall = cell.draw("wall_thickness", _u(rng, 0.004, 0.008) if carton else _u(rng, 0.01, 0.02))
    floor_t = cell.draw(
        "floor_thickness", _u(rng, 0.004, 0.008) if carton else _u(rng, 0.01, 0.02)
    )
    cell.params["kind"] = "carton" if carton else "tote"
    frame = _bearing_frame(bearing, distance, 0.0, turn)
    _open_box(cell, frame, "tote", length, width, height, wall, floor_t)
    footprint = _corners(frame, -length / 2, length / 2, -width / 2, width / 2)
    if carton:
        flare = cell.draw("flap_flare", _u(rng, 0.25, 1.0))
        flap = cell.draw("flap_length", _u(rng, 0.08, 0.16))
        for sign, axis, label, span in (
            (1.0, 0, "far", width),
            (-1.0, 0, "near", width),
            (1.0, 1, "left", length),
            (-1.0, 1, "right", length),
        ):
            # A flap hinged at the rim edge, turned outward by ``flare`` from vertical.
            out = np.zeros(3)
            out[axis] = sign
            hinge = out * (np.array([length, width, 0.0])[axis] / 2.0) + [0.0, 0.0, height]
            angle = sign * flare if axis == 0 else -sign * flare
            c, s = np.cos(angle), np.sin(angle)
            tilt = (
                np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
                if axis == 0
                else np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
            )
            centre = hinge + tilt @ np.array([0.0, 0.0, flap / 2.0])
            size = [wall, span, flap] if axis == 0 else [span, wall, flap]
            cell.box(f"tote_flap_{label}", frame, centre, size, tilt)
        reach_out = flap * np.sin(flare)
        footprint = _corners(
            frame,
            -length / 2 - reach_out,
            length / 2 + reach_out,
            -width / 2 - reach_out,
            width / 2 + reach_out,
        )
    _work_table(cell, rng, np.vstack([footprint, [[0.0, 0.0]]]))
    fit = _box_region(rng, frame, margin, length, width, height, wall, floor_t, (0.04, 0.25))
    if fit is None:
        return None
    centre, size = fit
    yaw = cell.draw("yaw_range", _u(rng, 0.3, 0.7854), 4)
    q1 = bearing + _u(rng, -1.2, 1.2)
    return Draw(
        cell,
        centre,
        size,
        _down_rotation(frame.yaw),
        [0.0, 0.0, yaw],
        _ready(q1),
        f"a {length:.2f} x {width:.2f} x {height:.2f} m {cell.params['kind']} on the table; "
        "top-down grasp above its floor",
    )


def overhead_bins(rng: np.random.Generator, margin: float) -> Draw | None:
    """One to three bins side by side on the table under an overhead obstruction (a camera
    or light bar, or a shelf board, on two posts); the target region is a top-down grasp
    in one bin, under the obstruction."""
    cell = _Cell()
    count = int(rng.integers(1, 4))
    cell.params["bins"] = count
    bearing = cell.draw("bearing", _u(rng, -0.4, 0.4))
    distance = cell.draw("distance", _u(rng, 0.48, 0.6))
    frame = _bearing_frame(bearing, distance, 0.0, _u(rng, -0.15, 0.15))
    length = cell.draw("bin_length", _u(rng, 0.3, 0.45))
    width = cell.draw("bin_width", _u(rng, 0.25, 0.4))
    height = cell.draw("bin_height", _u(rng, 0.1, 0.2))
    wall = cell.draw("bin_wall", _u(rng, 0.008, 0.02))
    gap = cell.draw("bin_gap", _u(rng, 0.02, 0.1))
    target = int(rng.integers(0, count))
    offsets = [(i - target) * (width + gap) for i in range(count)]
    for i, y in enumerate(offsets):
        bin_frame = _Frame(frame.world([0.0, y, 0.0]), frame.yaw)
        _open_box(cell, bin_frame, f"bin{i}", length, width, height, wall, wall)
    y0, y1 = min(offsets) - width / 2.0, max(offsets) + width / 2.0
    fit = _box_region(rng, frame, margin, length, width, height, wall, wall, (0.04, 0.2))
    if fit is None:
        return None
    centre, size = fit
    clearance = cell.draw("obstruction_clearance", _u(rng, 0.42, 0.65))
    bottom = centre[2] + size[2] / 2.0 + clearance
    plate = bool(rng.random() < 0.5)
    cell.params["obstruction"] = "shelf board" if plate else "bar"
    thick = _u(rng, 0.02, 0.04) if plate else _u(rng, 0.04, 0.1)
    deep = _u(rng, 0.2, 0.4) if plate else _u(rng, 0.04, 0.1)
    shift = cell.draw("obstruction_shift", _u(rng, -0.1, 0.12))
    post = _u(rng, 0.04, 0.06)
    y_post0, y_post1 = y0 - _u(rng, 0.05, 0.15), y1 + _u(rng, 0.05, 0.15)
    span = y_post1 - y_post0 + post
    y_mid = (y_post0 + y_post1) / 2.0
    cell.box("overhead", frame, [shift, y_mid, bottom + thick / 2.0], [deep, span, thick])
    for y, label in ((y_post0, "right"), (y_post1, "left")):
        cell.box(
            f"post_{label}",
            frame,
            [shift, y, (bottom + thick) / 2.0],
            [post, post, bottom + thick],
        )
    footprint = _corners(
        frame, -length / 2, max(length / 2, shift + deep / 2), y_post0 - post, y_post1 + post
    )
    _work_table(cell, rng, np.vstack([footprint, [[0.0, 0.0]]]))
    yaw = cell.draw("yaw_range", _u(rng, 0.3, 0.7854), 4)
    q1 = bearing + _u(rng, -1.2, 1.2)
    return Draw(
        cell,
        centre,
        size,
        _down_rotation(frame.yaw),
        [0.0, 0.0, yaw],
        _ready(q1),
        f"{count} bin(s) {length:.2f} x {width:.2f} x {height:.2f} m under a "
        f"{cell.params['obstruction']} {clearance:.2f} m above the grasp; top-down grasp in "
        f"bin {target}",
    )


def wall_between(rng: np.random.Generator, margin: float) -> Draw | None:
    """A wall (a guard or divider panel) or a fixture block standing on the table between
    the start and the target region (a top-down grasp): the arm goes over or around it."""
    cell = _Cell()
    goal_bearing = cell.draw("goal_bearing", _u(rng, -0.6, 0.6))
    radius = cell.draw("goal_radius", _u(rng, 0.45, 0.62))
    size = [cell.draw("region_x", _u(rng, 0.05, 0.25)), cell.draw("region_y", _u(rng, 0.05, 0.25))]
    z = cell.draw("region_height", _u(rng, 0.12, 0.3))
    size_z = cell.draw("region_z", _u(rng, 0.0, 0.05))
    centre = np.array([radius * np.cos(goal_bearing), radius * np.sin(goal_bearing), z])
    side = 1.0 if rng.random() < 0.5 else -1.0
    fixture = bool(rng.random() < 0.4)
    cell.params["obstacle"] = "fixture" if fixture else "wall"
    thick = _u(rng, 0.1, 0.2) if fixture else _u(rng, 0.02, 0.06)
    length = _u(rng, 0.15, 0.3) if fixture else _u(rng, 0.3, 0.6)
    height = cell.draw("obstacle_height", _u(rng, 0.2, 0.45) if fixture else _u(rng, 0.25, 0.5))
    # Angle from the region's centre to the obstacle's near face: the region's half
    # diagonal and the obstacle's margin fit between them, plus 2-8 cm.
    half_diag = float(np.hypot(*size)) / 2.0
    offset = half_diag + margin + _u(rng, 0.02, 0.08) + thick / 2.0
    wall_bearing = goal_bearing + side * np.arcsin(min(offset / radius, 0.95))
    inner = _u(rng, 0.22, 0.32) if not fixture else radius - length / 2.0
    frame = _bearing_frame(wall_bearing, 0.0, 0.0, 0.0)
    cell.box(
        cell.params["obstacle"],
        frame,
        [inner + length / 2.0, 0.0, height / 2.0],
        [length, thick, height],
    )
    start_bearing = wall_bearing + side * _u(rng, 0.45, 0.8)
    far = _corners(frame, inner, inner + length, -thick / 2, thick / 2)
    _work_table(cell, rng, np.vstack([far, centre[None, :2] + 0.15, centre[None, :2] - 0.15]))
    yaw = cell.draw("yaw_range", _u(rng, 0.3, 0.7854), 4)
    q = _ready(start_bearing)
    return Draw(
        cell,
        _r3(centre),
        _r3([size[0], size[1], size_z]),
        _down_rotation(goal_bearing + _u(rng, -0.3, 0.3)),
        [0.0, 0.0, yaw],
        q,
        f"a {height:.2f} m high {cell.params['obstacle']} between the start and a top-down "
        "grasp on the table",
    )


def bookshelf(rng: np.random.Generator, margin: float) -> Draw | None:
    """A bookshelf in front of the robot with books and boxes on its boards; the target
    region is the pre-grasp (a side grasp, the hand horizontal) of one box, 0.12 m or more
    in front of it."""
    cell = _Cell()
    mount = cell.draw("pedestal_height", _u(rng, 0.6, 0.9))
    corner = _pedestal(cell, rng, mount, (0.4, 0.6))
    bearing = cell.draw("bearing", _u(rng, -0.5, 0.5))
    distance = cell.draw("front_distance", _u(rng, max(0.45, corner + 0.08), 0.62))
    width = cell.draw("width", _u(rng, 0.8, 1.2))
    depth = cell.draw("depth", _u(rng, 0.28, 0.4))
    board_t = cell.draw("board_thickness", _u(rng, 0.015, 0.03))
    side_t = cell.draw("side_thickness", _u(rng, 0.015, 0.025))
    back_t = cell.draw("back_thickness", _u(rng, 0.005, 0.015))
    pitch = cell.draw("bay_pitch", _u(rng, 0.32, 0.45))
    low = cell.draw("bay_bottom", _u(rng, -0.12, 0.25))
    frame = _bearing_frame(bearing, distance, -mount, _u(rng, -0.15, 0.15))
    boards, target = _shelf_stack(rng, -mount, low, pitch)
    boards = [float(np.round(z, 3)) for z in boards]
    _shelf_unit(cell, frame, "shelf", width, depth, boards, board_t, side_t, back_t, -mount)
    inner = width / 2.0 - side_t
    # The object to grasp: a box or can, standing 0.13-0.25 m behind the front edge.
    obj_w = cell.draw("object_width", _u(rng, 0.05, 0.09))
    obj_d = cell.draw("object_depth", _u(rng, 0.05, 0.09))
    clear = boards[target + 1] - board_t - boards[target]
    obj_h = cell.draw("object_height", _u(rng, 0.08, min(0.22, clear - 0.03)))
    front = cell.draw("object_front", _u(rng, 0.13, min(0.25, depth - obj_d - 0.01)))
    y_lim = inner - margin - 0.05
    obj_y = cell.draw("object_lateral", _u(rng, -y_lim, y_lim))
    base_z = boards[target] + mount
    cell.box(
        "object", frame, [front + obj_d / 2.0, obj_y, base_z + obj_h / 2.0], [obj_d, obj_w, obj_h]
    )
    # Books and boxes on every board: none in front of the grasped object.
    placed = 0
    for b in range(len(boards) - 1):
        bay_clear = boards[b + 1] - board_t - boards[b]
        y = -inner + _u(rng, 0.0, 0.1)
        while True:
            book = bool(rng.random() < 0.7)
            w = _u(rng, 0.02, 0.05) if book else _u(rng, 0.06, 0.12)
            d = _u(rng, 0.15, depth - 0.03) if book else _u(rng, 0.06, 0.15)
            h = _u(rng, 0.12, min(0.3, bay_clear - 0.02)) if book else _u(rng, 0.06, 0.2)
            h = min(h, bay_clear - 0.02)
            if y + w > inner - 0.01:
                break
            x0 = depth - d - _u(rng, 0.0, 0.03)
            y_mid = y + w / 2.0
            blocked = b == target and abs(y_mid - obj_y) < (w + obj_w) / 2.0 + 0.04
            in_front = b == target and x0 < front
            if not blocked and not (in_front and abs(y_mid - obj_y) < 0.25) and h > 0.03:
                cell.box(
                    f"item{placed}",
                    frame,
                    [x0 + d / 2.0, y_mid, boards[b] + mount + h / 2.0],
                    [d, w, h],
                )
                placed += 1
            y += w + (_u(rng, 0.0, 0.01) if book else _u(rng, 0.02, 0.15))
            if rng.random() < 0.12:
                y += _u(rng, 0.1, 0.3)  # a gap in the row
    cell.params["items"] = placed
    z_lo = base_z + margin + 0.005
    z_hi = min(base_z + clear - margin - 0.005, base_z + max(obj_h, margin + 0.03))
    x_hi = front - margin - 0.005
    fit = _fit_region(
        rng,
        frame,
        [x_hi - 0.08, obj_y - 0.04, z_lo],
        [x_hi, obj_y + 0.04, max(z_lo, z_hi)],
        (0.03, 0.1),
        0.03,
    )
    if fit is None:
        return None
    centre, size = fit
    yaw_range = cell.draw("yaw_range", _u(rng, 0.0, 0.2))
    q1 = bearing + _u(rng, -0.9, 0.9)
    return Draw(
        cell,
        centre,
        size,
        _approach_rotation(frame, np.pi / 2),
        [0.0, 0.0, yaw_range],
        _ready(q1),
        f"a {width:.2f} m wide bookshelf {distance:.2f} m in front, {len(boards) - 1} bays, "
        f"{placed} books and boxes; side pre-grasp of a box in bay {target + 1}",
    )


def cage(rng: np.random.Generator, margin: float) -> Draw | None:
    """A guard cage on the table in front of the robot, open toward it (back, sides and
    roof panels, sometimes a header bar across the opening); the target region is a grasp
    inside, from above when the roof is high enough, else tilted in through the opening."""
    cell = _Cell()
    bearing = cell.draw("bearing", _u(rng, -0.5, 0.5))
    distance = cell.draw("opening_distance", _u(rng, 0.33, 0.45))
    frame = _bearing_frame(bearing, distance, 0.0, _u(rng, -0.2, 0.2))
    width = cell.draw("inner_width", _u(rng, 0.45, 0.8))
    depth = cell.draw("inner_depth", _u(rng, 0.35, 0.55))
    height = cell.draw("inner_height", _u(rng, 0.45, 0.8))
    panel = cell.draw("panel_thickness", _u(rng, 0.01, 0.03))
    cell.box(
        "cage_back",
        frame,
        [depth + panel / 2.0, 0.0, height / 2.0],
        [panel, width + 2.0 * panel, height],
    )
    for sign, label in ((1.0, "left"), (-1.0, "right")):
        cell.box(
            f"cage_{label}",
            frame,
            [depth / 2.0, sign * (width + panel) / 2.0, height / 2.0],
            [depth, panel, height],
        )
    cell.box(
        "cage_roof",
        frame,
        [(depth + panel) / 2.0, 0.0, height + panel / 2.0],
        [depth + panel, width + 2.0 * panel, panel],
    )
    header = 0.0
    if rng.random() < 0.5:
        header = cell.draw("header_height", _u(rng, 0.03, 0.08))
        cell.box(
            "cage_header", frame, [panel / 2.0, 0.0, height - header / 2.0], [panel, width, header]
        )
    footprint = _corners(frame, 0.0, depth + panel, -width / 2 - panel, width / 2 + panel)
    _work_table(cell, rng, np.vstack([footprint, [[0.0, 0.0]]]))
    z_lo = margin + 0.01
    headroom = height - header - margin
    # From above needs the wrist and forearm under the roof's margin: about 0.5 m of head
    # room over the TCP; lower cages get a grasp tilted in through the opening.
    low = _u(rng, np.radians(40.0), np.radians(60.0))
    tilt = cell.draw("tilt", 0.0 if headroom - z_lo >= 0.5 else low, 4)
    z_hi = min(z_lo + 0.12, headroom - (0.5 if tilt == 0.0 else 0.12))
    x_lo = 0.08 if tilt == 0.0 else 0.0
    x_hi = min(depth - margin - 0.01, 0.3 if tilt == 0.0 else 0.2)
    y_hi = width / 2.0 - margin - (HAND_HALF + 0.02 if tilt == 0.0 else 0.01)
    fit = _fit_region(
        rng, frame, [x_lo, -y_hi, z_lo], [x_hi, y_hi, max(z_lo, z_hi)], (0.04, 0.2), 0.04
    )
    if fit is None or z_hi < z_lo:
        return None
    centre, size = fit
    rotation = _down_rotation(frame.yaw) if tilt == 0.0 else _approach_rotation(frame, tilt)
    yaw = cell.draw("yaw_range", _u(rng, 0.2, 0.7854) if tilt == 0.0 else _u(rng, 0.0, 0.2), 4)
    q1 = bearing + _u(rng, -1.0, 1.0)
    return Draw(
        cell,
        centre,
        size,
        rotation,
        [0.0, 0.0, yaw],
        _ready(q1),
        f"a {width:.2f} x {depth:.2f} x {height:.2f} m cage open toward the robot; "
        + (
            "top-down grasp inside"
            if tilt == 0.0
            else f"grasp tilted {np.degrees(tilt):.0f} deg from vertical in through the opening"
        ),
    )


def under_table(rng: np.random.Generator, margin: float) -> Draw | None:
    """A table (0.6-0.9 m high) in front of a robot on a pedestal; the target region is
    under the table top, on the floor or on a low shelf between the legs, reached in under
    the front edge with the hand horizontal or tilted down."""
    cell = _Cell()
    mount = cell.draw("pedestal_height", _u(rng, 0.25, 0.45))
    corner = _pedestal(cell, rng, mount, (0.22, 0.3))
    floor = -mount
    cell.box("floor", _Frame(np.zeros(3), 0.0), [0.4, 0.0, floor - 0.025], [2.4, 2.4, 0.05])
    bearing = cell.draw("bearing", _u(rng, -0.5, 0.5))
    distance = cell.draw("front_distance", _u(rng, max(0.47, corner + 0.06), 0.6))
    frame = _bearing_frame(bearing, distance, floor, _u(rng, -0.2, 0.2))
    height = cell.draw("table_height", _u(rng, 0.6, 0.9))
    width = cell.draw("table_width", _u(rng, 0.8, 1.4))
    depth = cell.draw("table_depth", _u(rng, 0.5, 0.8))
    top_t = cell.draw("top_thickness", _u(rng, 0.02, 0.04))
    leg = cell.draw("leg_size", _u(rng, 0.04, 0.07))
    inset = cell.draw("leg_inset", _u(rng, 0.02, 0.06))
    cell.box("table_top", frame, [depth / 2.0, 0.0, height - top_t / 2.0], [depth, width, top_t])
    leg_h = height - top_t
    for x, y, label in (
        (inset + leg / 2, width / 2 - inset - leg / 2, "front_left"),
        (inset + leg / 2, -width / 2 + inset + leg / 2, "front_right"),
        (depth - inset - leg / 2, width / 2 - inset - leg / 2, "back_left"),
        (depth - inset - leg / 2, -width / 2 + inset + leg / 2, "back_right"),
    ):
        cell.box(f"leg_{label}", frame, [x, y, leg_h / 2.0], [leg, leg, leg_h])
    support = 0.0
    if rng.random() < 0.5:
        support = cell.draw("shelf_height", _u(rng, 0.1, 0.25))
        inner = width - 2.0 * (inset + leg)
        cell.box(
            "lower_shelf",
            frame,
            [depth / 2.0, 0.0, support - 0.01],
            [depth - 2.0 * (inset + leg), inner, 0.02],
        )
    z_lo = support + margin + 0.01
    z_hi = height - top_t - margin - 0.01
    tilt = cell.draw("tilt", _u(rng, np.radians(70.0), np.pi / 2), 4)
    y_hi = width / 2.0 - inset - leg - margin - 0.02
    fit = _fit_region(
        rng, frame, [0.0, -y_hi, z_lo], [0.15, y_hi, min(z_hi, z_lo + 0.15)], (0.04, 0.2), 0.04
    )
    if fit is None:
        return None
    centre, size = fit
    yaw = cell.draw("yaw_range", _u(rng, 0.0, 0.2))
    q1 = bearing + _u(rng, -1.0, 1.0)
    return Draw(
        cell,
        centre,
        size,
        _approach_rotation(frame, tilt),
        [0.0, 0.0, yaw],
        _ready(q1),
        f"a {height:.2f} m high table {distance:.2f} m in front of a {mount:.2f} m pedestal; "
        f"grasp under its top, the hand tilted {np.degrees(tilt):.0f} deg from vertical"
        + (f", on a shelf {support:.2f} m above the floor" if support else ", on the floor"),
    )


# --- the table of families, generation --------------------------------------------------


@dataclass(frozen=True)
class Family:
    """A named distribution of workcells.

    Attributes:
        name: the ``--family`` name.
        summary: one line saying what the cell is.
        draw: ``(rng, margin) -> draw`` of one cell (``None`` when the draw does not make a
            cell; :func:`generate` draws again). ``margin`` is a_r + a_o.
    """

    name: str
    summary: str
    draw: Callable[[np.random.Generator, float], Draw | None] = field(repr=False)

    def generate(self, seed: int) -> GeneratedCell:
        """The cell of ``seed`` (see :func:`generate`)."""
        return generate(self.name, seed)


#: Every family, by name: the one table ``scene generate`` reads.
FAMILIES: Mapping[str, Family] = {
    f.name: f
    for f in (
        Family("shelf_bay", "shelf bay beside the robot, reached from the side", shelf_bay),
        Family(
            "overhead_bins",
            "1-3 bins under an overhead bar or board, picked from above",
            overhead_bins,
        ),
        Family(
            "wall_between",
            "a wall or fixture block between the start and a table pick",
            wall_between,
        ),
        Family(
            "bookshelf", "bookshelf with books and boxes, side pre-grasp of one box", bookshelf
        ),
        Family("tote", "tote or open carton on the table, picked from above", tote),
        Family("cage", "guard cage open toward the robot, grasp inside it", cage),
        Family(
            "under_table", "table in front of a pedestal robot, pick under its top", under_table
        ),
    )
}


def family_names() -> list[str]:
    """The families' names, in the table's order."""
    return list(FAMILIES)


def _family(name: object) -> Family:
    if not isinstance(name, str) or name not in FAMILIES:
        near = difflib.get_close_matches(str(name), list(FAMILIES), n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise SceneError(f"unknown scene family {name!r}{hint}; known: {', '.join(FAMILIES)}")
    return FAMILIES[name]


@dataclass(frozen=True)
class GeneratedCell:
    """A generated cell and how it was made.

    Attributes:
        family: the family's name.
        seed: the seed.
        scene: the cell (name ``{family}_{seed:04d}``; it passes :func:`cell_problem`).
        data: the scene mapping (the scene format; what :attr:`text` writes).
        parameters: the drawn values that shape the cell (dimensions, placement, ...).
        description: one line describing this cell.
        draws: how many draws it took (1 unless earlier draws failed the check).
    """

    family: str
    seed: int
    scene: Scene
    data: Mapping[str, object]
    parameters: Mapping[str, object]
    description: str
    draws: int

    @property
    def text(self) -> str:
        """The scene YAML, with a header comment naming the family, seed and parameters."""
        params = ", ".join(f"{k} {v}" for k, v in self.parameters.items())
        header = (
            f"Generated cell: family {self.family}, seed {self.seed} (`urplanner scene "
            f"generate --family {self.family} --seed {self.seed}`, urplanner_core.scene."
            f"families; draw {self.draws}): {self.description}. Drawn: {params}."
        )
        lines = textwrap.wrap(header, 97, break_on_hyphens=False)
        body = yaml.safe_dump(dict(self.data), sort_keys=False, default_flow_style=None, width=99)
        return "".join(f"# {line}\n" for line in lines) + body


@cache
def _robot() -> RobotModel:
    return load_robot(ROBOT)


def _scene_data(name: str, draw: Draw, start: np.ndarray) -> dict[str, object]:
    return {
        "name": name,
        "frame_id": "world",
        "robot": ROBOT,
        "base_pose": {"position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]},
        "safety_offset": SAFETY_OFFSET,
        "obstacles": draw.cell.boxes,
        "target_region": {
            "center": draw.region_center,
            "size": draw.region_size,
            "orientation": _quat(draw.region_rotation),
            "orientation_range": [float(np.round(v, 4)) + 0.0 for v in draw.orientation_range],
        },
        "start_configuration": [float(v) + 0.0 for v in start],
        "tolerances": dict(TOLERANCES),
    }


def _region_gap(scene: Scene, q: np.ndarray) -> float:
    """Distance (m) of the TCP at ``q`` from the target region's box (world frame)."""
    tcp = scene.world_T_base @ scene.robot.tcp_pose(q)
    region = scene.target_region
    outside = np.maximum(np.abs(tcp[:3, 3] - region.center) - region.size / 2.0, 0.0)
    return float(np.linalg.norm(outside))


def _start_problem(scene: Scene, q: np.ndarray) -> str | None:
    """Why ``q`` is not a start for ``scene``: within a_r + a_o + :data:`START_CLEARANCE` of
    an obstacle, or its TCP within :data:`START_GAP` of the target region."""
    margin = scene.robot.max_radius + scene.safety_offset + START_CLEARANCE
    boxes = scene.obstacles.transformed(scene.base_T_world).expanded(margin)
    problem = start_collision(scene, q, boxes)
    if problem is not None:
        return f"start {problem} (+ {START_CLEARANCE} m start clearance)"
    gap = _region_gap(scene, q)
    if gap < START_GAP:
        return f"start TCP {gap:.3f} m from the target region (at least {START_GAP} m)"
    return None


def _joint_round(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """``q`` 1 mrad inside the joint limits, rounded to the milliradian (still inside)."""
    return np.round(np.clip(q, robot.lower + 1e-3, robot.upper - 1e-3), 3) + 0.0


def _derive_start(
    scene: Scene, nominal: np.ndarray, rng: np.random.Generator
) -> np.ndarray | None:
    """The first collision-free start (:func:`_start_problem`) among jittered copies of the
    nominal start (uniform, ±0.15 rad per joint at first, widening to ±0.8 rad), rounded to
    the milliradian."""
    robot = scene.robot
    for attempt in range(START_TRIES):
        spread = 0.15 + 0.65 * attempt / (START_TRIES - 1)
        q = _joint_round(robot, nominal + spread * rng.uniform(-1.0, 1.0, robot.dof))
        if _start_problem(scene, q) is None:
            return q
    return None


def unreachable_goals(scene: Scene, per_axis: int = IK_GOALS_PER_AXIS) -> np.ndarray:
    """The sub-area-centre goals of ``scene``'s target region (``per_axis``², at its
    nominal orientation, world frame) that have no collision-free IK solution: ``(k, 3)``.

    A goal is reachable when damped least squares (the geometric Jacobian of the robot's
    chain, position and 0.3 m/rad-weighted orientation error, λ = 0.05, steps of at most
    0.3 rad) converges from one of :data:`IK_SEEDS` seeds (the start configuration,
    solutions of goals already reached, and random ones from a fixed generator: the answer
    is a function of the scene) to within 0.1 mm and 1 mrad of it, in the joint limits and
    clear of the obstacles expanded by a_r + a_o. The planner is IK-free; this checks that
    the region holds goals the arm can be at, as the shipped scenes' tests do with
    ``planning.ik`` (which the scene package cannot import: the planning package imports
    it). The region's centre goes first, then the four corner sub-areas (seeded with the
    centre's solution), then the rest (seeded with those five); where a stage fails, the
    goals it missed are returned and the later stages are not tried.
    """
    centres = scene.target_region.sub_area_centres(per_axis)
    last = per_axis - 1
    middle = (per_axis // 2) * per_axis + per_axis // 2
    corners = sorted({0, last, last * per_axis, per_axis * per_axis - 1} - {middle})
    rest = [i for i in range(len(centres)) if i != middle and i not in corners]
    hints = np.zeros((0, scene.robot.dof))
    for stage in ([middle], corners, rest):
        found, solutions = _ik_solve(scene, centres[stage], hints)
        if not found.all():
            return centres[stage][~found]
        hints = np.vstack([hints, solutions])
    return centres[:0]


def _ik_solve(
    scene: Scene, positions: np.ndarray, hints: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Whether each world goal position ``(G, 3)`` (at the region's nominal orientation)
    has a collision-free IK solution ``(G,)``, and those solutions ``(found, dof)`` (see
    :func:`unreachable_goals`); every goal's seeds are the start, ``hints (H, dof)`` and
    random configurations, :data:`IK_SEEDS` in all."""
    robot, chain = scene.robot, scene.robot.chain
    count, dof = len(positions), robot.dof
    goals = scene.goal_in_base(positions, scene.target_region.rotation[None])
    goals = np.repeat(goals, IK_SEEDS, axis=0)
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, (count, IK_SEEDS, dof))
    fixed = np.vstack([robot.clip(scene.start_configuration)[None], hints])[: IK_SEEDS // 2]
    q[:, : len(fixed)] = fixed
    q = q.reshape(count * IK_SEEDS, dof)
    owner = np.repeat(np.arange(count), IK_SEEDS)
    tcp_index = chain.frame_index(robot.tcp_frame)
    tcp_joint, joint_T_tcp = int(chain.frame_joint[tcp_index]), chain.joint_T_frame[tcp_index]
    weight = np.array([1.0, 1.0, 1.0, 0.3, 0.3, 0.3])
    damping = np.eye(6) * 0.05**2
    found = np.zeros(count, dtype=bool)
    solutions = np.zeros((count, dof))
    expanded = scene.expanded_obstacles
    for iteration in range(IK_ITERS):
        joints = joint_poses(chain, q)
        parent = joints[:, tcp_joint] if tcp_joint >= 0 else np.eye(4)
        tcp = parent @ joint_T_tcp
        e_pos = goals[:, :3, 3] - tcp[:, :3, 3]
        e_rot = rotvec_of(goals[:, :3, :3] @ np.transpose(tcp[:, :3, :3], (0, 2, 1)))
        done = (np.linalg.norm(e_pos, axis=1) < 1e-4) & (np.linalg.norm(e_rot, axis=1) < 1e-3)
        if iteration % 10 == 9 or iteration == IK_ITERS - 1:
            fresh = np.flatnonzero(done & ~found[owner])
            if fresh.size:
                p_start, p_end, _ = robot.segment_points(q[fresh])
                ovl = segment_box_overlap(p_start, p_end, expanded, scene.segment_pad)
                free = ~np.any(ovl > 0.0, axis=(1, 2))
                for row in fresh[free]:
                    if not found[owner[row]]:
                        found[owner[row]] = True
                        solutions[owner[row]] = q[row]
                # A seed that converged into a collision starts over from a fresh one.
                stuck = fresh[~free]
                q[stuck] = rng.uniform(robot.lower, robot.upper, (len(stuck), dof))
                done[stuck] = False
            if found.all():
                break
        axes = np.einsum("bjik,jk->bji", joints[:, :, :3, :3], chain.axes)
        lin = np.cross(axes, tcp[:, None, :3, 3] - joints[:, :, :3, 3])
        jac = np.concatenate([np.transpose(lin, (0, 2, 1)), np.transpose(axes, (0, 2, 1))], 1)
        jac = jac * weight[None, :, None]
        err = np.concatenate([e_pos, e_rot], axis=1) * weight
        step = np.linalg.solve(jac @ np.transpose(jac, (0, 2, 1)) + damping, err[..., None])
        dq = np.einsum("bji,bj->bi", jac, step[..., 0])
        dq /= np.maximum(1.0, np.abs(dq).max(axis=1) / 0.3)[:, None]
        dq[done | found[owner]] = 0.0
        q = np.clip(q + dq, robot.lower, robot.upper)
    return found, solutions[found]


def _quick_problem(scene: Scene) -> str | None:
    """:func:`cell_problem` but the reachability check."""
    try:
        check_scene_semantics(scene)
    except SceneError as exc:
        return str(exc)
    report = region_report(scene, CHECK_SAMPLES, CHECK_SEED)
    if not report.fully_accepted:
        corners = f", {report.corners_refused} of the centre and corners refused"
        return report.line() + (corners if report.corners_refused else "")
    return _start_problem(scene, scene.start_configuration)


def _in(points: np.ndarray, point: np.ndarray) -> bool:
    return bool(np.any(np.all(np.abs(points - point) < 1e-9, axis=1)))


def _reach_problem(missing: np.ndarray) -> str:
    return (
        f"{len(missing)} of the {IK_GOALS_PER_AXIS**2} sub-area-centre goals of the target "
        f"region have no collision-free IK solution (the first at "
        f"{np.round(missing[0], 3).tolist()}; the centre, the corner sub-areas and the rest "
        "are tried in turn, a stage only when the one before passes)"
    )


def cell_problem(scene: Scene) -> str | None:
    """Why ``scene`` is not an acceptable generated cell, or ``None``.

    What ``urplanner scene check`` checks (:func:`~urplanner_core.scene.scene.
    check_scene_semantics`: the workspace bound, the start clear of the obstacles expanded
    by a_r + a_o, some goal of the region accepted), and stricter: the planner service
    accepts the whole target region (its centre, 8 corners and the
    :data:`~urplanner_core.scene.moveit.CHECK_SAMPLES` goals ``scene check`` draws), the
    start keeps :data:`START_CLEARANCE` more and its TCP stays :data:`START_GAP` from the
    region, and each of the region's 25 sub-area-centre goals has a collision-free IK
    solution (:func:`unreachable_goals`).
    """
    problem = _quick_problem(scene)
    if problem is not None:
        return problem
    missing = unreachable_goals(scene)
    return _reach_problem(missing) if len(missing) else None


#: When some goals of a drawn region have no collision-free IK solution but its centre
#: has, the region is shrunk about its centre by this factor (at most :data:`SHRINKS`
#: times) before the cell is drawn again.
SHRINK = 0.6
SHRINKS = 2


def generate(family: str, seed: int) -> GeneratedCell:
    """The cell family ``family`` draws for ``seed`` (an integer >= 0).

    The same arguments give the same cell (and :attr:`GeneratedCell.text` the same bytes).
    A draw that does not pass :func:`cell_problem` is drawn again from the same generator
    (where only the reachability check fails and the region's centre is reachable, the
    region is first shrunk about its centre, :data:`SHRINK`), at most :data:`MAX_DRAWS`
    times; then :class:`SceneError` says why the last draw failed. An unknown family or a
    bad seed is a :class:`SceneError` too.
    """
    fam = _family(family)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SceneError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    robot = _robot()
    margin = robot.max_radius + SAFETY_OFFSET
    rng = np.random.default_rng(seed)
    name = f"{fam.name}_{seed:04d}"
    why = "no draw made a cell"
    for attempt in range(1, MAX_DRAWS + 1):
        draw = fam.draw(rng, margin)
        if draw is None:
            why = "the drawn dimensions leave no room for the target region"
            continue
        nominal = _joint_round(robot, draw.nominal_start)
        data = _scene_data(name, draw, nominal)
        scene = scene_from_dict(data, name=name, robot=robot)
        start = _derive_start(scene, nominal, rng)
        if start is None:
            why = (
                f"no start within {START_TRIES} tries near the nominal one: "
                f"{_start_problem(scene, nominal)}"
            )
            continue
        data["start_configuration"] = [float(v) + 0.0 for v in start]
        for shrink in range(SHRINKS + 1):
            scene = scene_from_dict(data, name=name, robot=robot)
            problem = _quick_problem(scene)
            if problem is not None:
                why = problem
                break
            missing = unreachable_goals(scene)
            if not len(missing):
                return GeneratedCell(
                    family=fam.name,
                    seed=seed,
                    scene=scene,
                    data=data,
                    parameters=dict(draw.cell.params),
                    description=draw.description,
                    draws=attempt,
                )
            why = _reach_problem(missing)
            region = scene.target_region
            if shrink == SHRINKS or _in(missing, region.center):
                break
            draw.cell.params["region_shrink"] = round(SHRINK ** (shrink + 1), 3)
            data["target_region"]["size"] = _r3(np.floor(region.size * SHRINK * 1000) / 1000)
    raise SceneError(
        f"family '{fam.name}', seed {seed}: none of {MAX_DRAWS} draws passes the scene check; "
        f"the last: {why}"
    )
