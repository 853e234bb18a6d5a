"""Per-segment capsule radii fitted to a robot's collision meshes (``urplanner robot fit-radii``).

One radius a_r for every segment models the Panda's hand and forearm as tubes 13 cm across;
a radius per segment fits each link. The fit keeps the containment guarantee of the single
radius: over ``configurations`` random configurations (within the limits), every vertex of
every collision geometry but the root link's (bolted to the table, never checked) lies
inside some segment's capsule. Vertices are the URDF collision meshes' (scaled) and points
on the primitives' surfaces.

Algorithm: each vertex first goes to its nearest segment, and a segment's radius is the
largest distance of the vertices it holds (so every vertex is inside). Then, largest radius
first, a segment's radius is lowered to the largest distance of the vertices that no other
capsule holds at its current radius, until no radius changes: every step keeps every vertex
inside, and no radius can be lowered alone afterwards. The fitted radii are then measured
on fresh configurations (:attr:`RadiiFit.held_out_contained`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from urplanner_core.robot.model import RobotModel, RobotModelError

#: Points per primitive (box, cylinder, sphere) surface.
PRIMITIVE_POINTS = 400
#: Rounding up of the fitted radii (m): a radius is reported and written in whole mm.
ROUND_TO = 0.001


@dataclass(frozen=True)
class RadiiFit:
    """The fitted radii and how well they hold.

    Attributes:
        radii: ``(S,)`` per-segment radius (m), rounded up to :data:`ROUND_TO`.
        single: the smallest single radius that contains every vertex (m).
        contained: share of (configuration, vertex) pairs inside some capsule on the fit's
            configurations (1.0 by construction).
        held_out_contained: the same share on as many fresh configurations.
        worst_outside: largest distance (m) by which a held-out vertex lies outside every
            capsule (0 when all are inside).
        configurations: configurations of the fit.
        vertices: vertices per configuration.
    """

    radii: np.ndarray
    single: float
    contained: float
    held_out_contained: float
    worst_outside: float
    configurations: int
    vertices: int


def _point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(C, N, S)`` distances of ``points (C, N, 3)`` to the segments ``a, b (C, S, 3)``."""
    ab = b - a  # (C, S, 3)
    ap = points[:, :, None, :] - a[:, None, :, :]  # (C, N, S, 3)
    denom = np.maximum(np.einsum("csi,csi->cs", ab, ab), 1e-18)
    t = np.clip(np.einsum("cnsi,csi->cns", ap, ab) / denom[:, None, :], 0.0, 1.0)
    closest = a[:, None, :, :] + t[..., None] * ab[:, None, :, :]
    return np.linalg.norm(points[:, :, None, :] - closest, axis=-1)


class _Geometry:
    """The robot's collision geometry as point clouds on its links (pinocchio)."""

    def __init__(self, robot: RobotModel) -> None:
        import pinocchio as pin

        if robot.urdf_path is None and robot.urdf_xml is None:
            raise RobotModelError(f"robot '{robot.name}': no URDF to fit the radii to")
        dirs = [str(p) for p in robot.package_dirs]
        if robot.urdf_path is not None:
            full = pin.buildModelFromUrdf(str(robot.urdf_path))
            geom = pin.buildGeomFromUrdf(
                full, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=dirs
            )
        else:
            full = pin.buildModelFromXML(robot.urdf_xml)
            geom = pin.buildGeomFromUrdfString(
                full, robot.urdf_xml, pin.GeometryType.COLLISION, package_dirs=dirs
            )
        q_ref = pin.neutral(full)
        locks = []
        for name, value in robot.locked_joints.items():
            if full.existJointName(name):
                jid = full.getJointId(name)
                locks.append(jid)
                q_ref[full.joints[jid].idx_q] = value
        model, geom = pin.buildReducedModel(full, geom, locks, q_ref)
        root = full.frames[1].name if len(full.frames) > 1 else ""
        self.model, self.geom, self.pin = model, geom, pin
        self.q_index = np.array(
            [model.joints[model.getJointId(n)].idx_q for n in robot.joint_names], dtype=int
        )
        self.ids: list[int] = []
        self.clouds: list[np.ndarray] = []
        for gid, obj in enumerate(geom.geometryObjects):
            if model.frames[obj.parentFrame].name == root:
                continue
            cloud = _cloud(obj)
            if cloud is not None and len(cloud):
                self.ids.append(gid)
                self.clouds.append(cloud)
        if not self.ids:
            raise RobotModelError(f"robot '{robot.name}': its URDF has no collision geometry")
        self.count = sum(len(c) for c in self.clouds)

    def points(self, q: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world (base-frame) points of the geometry at ``q (dof,)``."""
        pin = self.pin
        full_q = pin.neutral(self.model)
        full_q[self.q_index] = q
        data, gdata = self.model.createData(), self.geom.createData()
        pin.updateGeometryPlacements(self.model, data, self.geom, gdata, full_q)
        out = []
        for gid, cloud in zip(self.ids, self.clouds, strict=True):
            placement = gdata.oMg[gid]
            out.append(cloud @ placement.rotation.T + placement.translation)
        return np.concatenate(out)


def _cloud(obj: object) -> np.ndarray | None:
    """Points of one geometry object in its own frame: mesh vertices or primitive surface
    points."""
    import coal

    shape = obj.geometry
    rng = np.random.default_rng(0)
    if isinstance(shape, coal.Box):
        half = np.asarray(shape.halfSide, dtype=float)
        pts = rng.uniform(-1.0, 1.0, (PRIMITIVE_POINTS, 3))
        axis = np.argmax(np.abs(pts), axis=1)
        pts[np.arange(len(pts)), axis] = np.sign(pts[np.arange(len(pts)), axis])
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        return np.vstack([pts, corners]) * half
    if isinstance(shape, coal.Sphere):
        v = rng.normal(size=(PRIMITIVE_POINTS, 3))
        return shape.radius * v / np.linalg.norm(v, axis=1, keepdims=True)
    if isinstance(shape, coal.Cylinder | coal.Capsule):
        angle = rng.uniform(0, 2 * np.pi, PRIMITIVE_POINTS)
        z = rng.uniform(-shape.halfLength, shape.halfLength, PRIMITIVE_POINTS)
        ring = np.stack([shape.radius * np.cos(angle), shape.radius * np.sin(angle), z], 1)
        caps = ring.copy()
        caps[:, 2] = np.where(rng.random(PRIMITIVE_POINTS) < 0.5, -1, 1) * shape.halfLength
        if isinstance(shape, coal.Capsule):
            caps[:, 2] += np.sign(caps[:, 2]) * shape.radius
        return np.vstack([ring, caps])
    mesh_path = getattr(obj, "meshPath", "")
    if mesh_path and Path(mesh_path).is_file():
        import trimesh

        mesh = trimesh.load(mesh_path, force="mesh")
        return np.asarray(mesh.vertices, dtype=float) * np.asarray(obj.meshScale, dtype=float)
    return None


def _distances(
    robot: RobotModel, geometry: _Geometry, q: np.ndarray
) -> np.ndarray:
    """``(C * N, S)``: every vertex's distance to every segment over configurations ``q``."""
    points = np.stack([geometry.points(qk) for qk in q])  # (C, N, 3)
    p_start, p_end, _ = robot.segment_points(q)
    return _point_segment_distance(points, p_start, p_end).reshape(-1, robot.n_segments)


def _lower(d: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Lower each radius as far as every vertex stays inside some capsule (module doc)."""
    radii = radii.copy()
    for _ in range(50):
        changed = False
        for k in np.argsort(-radii):
            others = np.delete(np.arange(len(radii)), k)
            held = np.any(d[:, others] <= radii[others], axis=1)
            need = float(d[~held, k].max()) if np.any(~held) else 0.0
            if need < radii[k] - 1e-12:
                radii[k] = need
                changed = True
        if not changed:
            break
    return radii


def fit_radii(robot: RobotModel, configurations: int = 200, seed: int = 0) -> RadiiFit:
    """Fit per-segment radii to ``robot``'s collision geometry (module docstring)."""
    if configurations < 1:
        raise ValueError("configurations must be >= 1")
    geometry = _Geometry(robot)
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.lower, robot.upper, (configurations, robot.dof))
    d = np.concatenate([_distances(robot, geometry, chunk) for chunk in np.array_split(
        q, max(1, configurations // 20))])
    nearest = np.argmin(d, axis=1)
    radii = np.zeros(robot.n_segments)
    for k in range(robot.n_segments):
        mine = nearest == k
        radii[k] = float(d[mine, k].max()) if mine.any() else 0.0
    radii = _lower(d, radii)
    # Whole millimetres up; a segment that holds no vertex keeps the smallest radius used.
    radii = np.ceil(radii / ROUND_TO - 1e-9) * ROUND_TO
    floor = float(radii[radii > 0].min()) if np.any(radii > 0) else ROUND_TO
    radii = np.where(radii > 0, radii, floor)
    single = float(d.min(axis=1).max())
    inside = np.any(d <= radii + 1e-12, axis=1)
    fresh = rng.uniform(robot.lower, robot.upper, (configurations, robot.dof))
    d_fresh = np.concatenate([_distances(robot, geometry, chunk) for chunk in np.array_split(
        fresh, max(1, configurations // 20))])
    outside = (d_fresh - radii).min(axis=1)
    return RadiiFit(
        radii=radii,
        single=single,
        contained=float(inside.mean()),
        held_out_contained=float(np.mean(outside <= 1e-12)),
        worst_outside=float(max(outside.max(), 0.0)),
        configurations=configurations,
        vertices=geometry.count,
    )


def fitted_spec(
    spec: Path, fit: RadiiFit, out_dir: Path, name: str, command: str
) -> str:
    """The robot spec ``spec`` with each segment's fitted radius, as YAML text for
    ``out_dir/robot.yaml`` (the URDF and package paths re-expressed from there)."""
    import os

    import yaml

    from urplanner_core.robot.model import _read_spec

    data = _read_spec(spec)
    if not isinstance(data, dict):
        raise RobotModelError(f"{spec}: a robot spec must be a YAML mapping")
    old_root, new_root = spec.parent.parent.resolve(), out_dir.parent.resolve()

    def moved(rel: object) -> str:
        return os.path.relpath((old_root / str(rel)).resolve(), new_root)

    data = dict(data)
    data["name"] = name
    data["urdf"] = moved(data["urdf"])
    data["package_dirs"] = [moved(p) for p in data.get("package_dirs", ["."])]
    segments = [dict(seg) for seg in data["segments"]]
    if len(segments) != len(fit.radii):
        raise RobotModelError(f"{spec}: {len(segments)} segments, {len(fit.radii)} radii")
    for seg, radius in zip(segments, fit.radii, strict=True):
        seg["radius"] = round(float(radius), 4)
    data["segments"] = segments
    data["link_radius"] = round(float(fit.radii.max()), 4)
    import textwrap

    text = (
        f"Generated by `{command}` from {spec.parent.name}/{spec.name}: a capsule radius "
        "per segment, fitted to the URDF collision geometry (urplanner_core.robot.radii). "
        f"Over {fit.configurations} random configurations every one of the {fit.vertices} "
        "vertices (root link excluded) lies inside some capsule; on as many fresh ones "
        f"{100 * fit.held_out_contained:.3f} % do (worst {1000 * fit.worst_outside:.1f} mm "
        f"outside). The smallest single radius containing them all: {fit.single:.4f} m. "
        "link_radius: the largest segment radius."
    )
    header = "".join(f"# {line}\n" for line in textwrap.wrap(text, 97, break_on_hyphens=False))
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=99)


def add_parser(sub: object) -> None:
    """Register ``urplanner robot`` (``fit-radii``)."""
    import argparse

    robot = sub.add_parser("robot", help="robot models: fit per-segment capsule radii")
    robot_sub = robot.add_subparsers(dest="robot_command", required=True)
    fit = robot_sub.add_parser(
        "fit-radii",
        help="a copy of a robot spec with a capsule radius per segment, fitted to its meshes",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    fit.add_argument("spec", help="robot spec name (panda) or robot.yaml path")
    fit.add_argument(
        "--out", type=Path, required=True, help="folder of the new spec (writes robot.yaml)"
    )
    fit.add_argument("--name", help="the new robot's name (default: the folder's name)")
    fit.add_argument("--configurations", type=int, default=200)
    fit.add_argument("--seed", type=int, default=0)
    fit.add_argument("--overwrite", action="store_true")
    fit.set_defaults(func=_run)


def _run(args: object) -> int:
    from urplanner_core.errors import UserError
    from urplanner_core.robot.model import load_robot_spec, models_dir
    from urplanner_core.safe_io import write_atomically

    spec = Path(args.spec)
    if spec.suffix not in (".yaml", ".yml"):
        spec = models_dir() / "robots" / args.spec / "robot.yaml"
    if not spec.is_file():
        raise UserError(f"robot spec not found: {spec}")
    target = args.out / "robot.yaml"
    if target.exists() and not args.overwrite:
        raise UserError(f"{target} exists; pass --overwrite to replace it")
    if args.configurations < 1:
        raise UserError("--configurations must be >= 1")
    robot = load_robot_spec(spec)
    fit = fit_radii(robot, args.configurations, args.seed)
    command = (
        f"urplanner robot fit-radii {args.spec} --out {args.out} --configurations "
        f"{args.configurations} --seed {args.seed}"
    )
    text = fitted_spec(spec, fit, args.out, args.name or args.out.name, command)
    args.out.mkdir(parents=True, exist_ok=True)
    write_atomically(target, lambda tmp: tmp.write_text(text), "robot spec")
    fitted = load_robot_spec(target)  # the written spec loads, with the fitted radii
    print(f"wrote {target}: radii {', '.join(f'{r:.3f}' for r in fitted.segment_radii)} m")
    print(
        f"  single radius that contains every vertex: {fit.single:.4f} m (was "
        f"{robot.link_radius:.4f}); held-out configurations: "
        f"{100 * fit.held_out_contained:.3f} % of vertices inside"
    )
    return 0
