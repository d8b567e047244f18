"""The ghost controller drawn beside the robot: a translucent copy of the arm (its capsules, or a URDF arm's
collision shapes: no second load of the visual meshes), its EE, its EE trail and its critical pair, shown while the
snapshot has a ghost (tb_core/scenario/ghost.py).

The ghost's critical pair is a dashed segment in the ghost's blue, thinner than the robot's (app/ui/avoidance.py,
grey, orange or red by distance), with small dots at its witness points: the two pairs can lie side by side and
still be told apart."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import trimesh
import viser

from app.session import Snapshot
from app.ui.deadband import POSITION_M, place, visibly_different
from app.ui.geometry import matrix_to_quat, polyline
from app.ui.trail import GrowingPolyline
from tb_core.collision.link_shapes import collision_shapes
from tb_core.robot.model import RobotModel
from tb_core.robot.urdf import load_arm

GHOST_RGB = (90, 150, 255)
GHOST_OPACITY = 0.35
TRAIL_POINTS = 300
PAIR_DASHES = 7  # drawn pieces of the critical pair (with the gaps between them, 2 * PAIR_DASHES - 1 equal parts)
PAIR_THICKNESS = 0.004  # m: under half the robot's pair (0.01)


def dashes(start: np.ndarray, end: np.ndarray, n: int = PAIR_DASHES) -> np.ndarray:
    """A dashed segment from `start` to `end` as (n, 2, 3) line segments: n equal dashes with n - 1 gaps of the same
    length between them, the first starting at `start` and the last ending at `end`."""
    s = np.linspace(0.0, 1.0, 2 * n)[:, None]
    points = (1.0 - s) * np.asarray(start, dtype=float) + s * np.asarray(end, dtype=float)
    return points.reshape(n, 2, 3)


class GhostDrawing:
    """The ghost of the scenario's robot: built hidden for each scenario, shown and placed from `snap.ghost`, hidden
    while it is off."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.scene = scene
        self.handles: list[viser.MeshHandle] = []
        self.ee = scene.add_icosphere("/ghost/ee", radius=0.015, color=GHOST_RGB, visible=False, cast_shadow=False)
        self.trail = GrowingPolyline(scene, "/ghost_trail", GHOST_RGB, 0.006, TRAIL_POINTS, POSITION_M)
        self.pair = scene.add_line_segments(
            "/ghost_critical", polyline(np.zeros((2, 3))), colors=GHOST_RGB, thickness=PAIR_THICKNESS, visible=False
        )
        self.pair_ends = scene.add_point_cloud(  # float32: viser's default float16 is off by up to 0.25 mm at 1 m
            "/ghost_critical/ends",
            np.zeros((2, 3)),
            colors=GHOST_RGB,
            point_size=0.015,
            point_shape="circle",
            precision="float32",
        )
        self._pair_drawn: np.ndarray | None = None  # the witness points last sent
        self.visible = False
        self.robot: RobotModel | None = None

    @staticmethod
    def key(snap: Snapshot) -> Any:
        return snap.scenario

    def rebuild(self, snap: Snapshot) -> None:
        """The links of a new scenario's robot, hidden."""
        scene = self.scene
        for handle in self.handles:
            handle.remove()
        self.trail.clear()
        if snap.robot_source is None:  # the papers' robots: their URDF's visual capsules
            root = snap.root if snap.root in ("fixed", "planar", "freeflyer") else "fixed"
            self.robot = RobotModel.from_urdf(snap.urdf_path, root=root)  # type: ignore[arg-type]
            self._geom = pin.buildGeomFromUrdf(self.robot.model, snap.urdf_path, pin.GeometryType.VISUAL)
            self._geom_data = self._geom.createData()
            meshes = [_capsule(obj) for obj in self._geom.geometryObjects]
            self._shapes = None
        else:  # a URDF arm: the collision shapes the avoidance measures, small hulls and primitives
            self.robot = load_arm(snap.robot_source).robot
            self._shapes = collision_shapes(snap.robot_source, self.robot)
            meshes = [s.mesh for s in self._shapes]
        self.handles = [
            scene.add_mesh_simple(
                f"/ghost/link{i}",
                np.asarray(m.vertices, dtype=np.float32),
                np.asarray(m.faces, dtype=np.uint32),
                color=GHOST_RGB,
                opacity=GHOST_OPACITY,
                visible=False,
                cast_shadow=False,
                receive_shadow=False,
            )
            for i, m in enumerate(meshes)
        ]
        self.visible = False
        self.ee.visible = False

    def record(self, snap: Snapshot) -> None:
        """The ghost's EE into its trail (a ghost turned off forgets its trail)."""
        if snap.ghost is None:
            if len(self.trail):
                self.trail.clear()
            return
        self.trail.append(snap.ghost.ee_position)

    def clear(self) -> None:
        self.trail.clear()

    def update(self, snap: Snapshot) -> None:
        ghost, robot = snap.ghost, self.robot
        if ghost is None or ghost.q_pin is None or robot is None:
            self._show(False)
            self._update_pair(None)
            self.trail.draw()
            return
        robot.update(ghost.q_pin)
        if self._shapes is None:
            pin.updateGeometryPlacements(robot.model, robot.data, self._geom, self._geom_data)
            placements = [(p.rotation, p.translation) for p in self._geom_data.oMg]
        else:
            placements = [s.place(robot.placements[s.frame_id]) for s in self._shapes]
        for handle, (R, t) in zip(self.handles, placements, strict=True):
            place(handle, t, matrix_to_quat(R))
        place(self.ee, ghost.ee_position)
        has_pair = ghost.witness is not None and ghost.witness_obstacle is not None
        self._update_pair((ghost.witness, ghost.witness_obstacle) if has_pair else None)
        self.trail.draw()
        self._show(True)

    def _update_pair(self, pair: tuple[np.ndarray, np.ndarray] | None) -> None:
        """The ghost's critical pair, sent only when it appears, goes or one of its ends moved visibly."""
        shown = pair is not None
        if shown != self.pair.visible:
            self.pair.visible = shown
        if pair is None:
            self._pair_drawn = None
            return
        ends = np.array(pair, dtype=float)
        if self._pair_drawn is not None and not visibly_different(ends, self._pair_drawn):
            return
        self._pair_drawn = ends
        self.pair.points = dashes(ends[0], ends[1])
        self.pair_ends.points = ends

    def _show(self, visible: bool) -> None:
        if self.visible == visible:
            return
        self.visible = visible
        for handle in (*self.handles, self.ee):
            handle.visible = visible

    def remove(self) -> None:
        for handle in (*self.handles, self.ee, self.pair_ends, self.pair):
            handle.remove()
        self.trail.remove()


def _capsule(obj: pin.GeometryObject) -> trimesh.Trimesh:
    """A link capsule of the papers' URDFs (a cylinder of `radius` and `2 halfLength` along z, rounded ends)."""
    radius = float(getattr(obj.geometry, "radius", 0.03))
    length = 2.0 * float(getattr(obj.geometry, "halfLength", 0.0))
    return trimesh.creation.capsule(height=length, radius=radius, count=[16, 16])
