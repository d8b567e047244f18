"""What the scene shows of collision avoidance (TPM paper, section III-B): the critical pair, its repulsion, and the
two distances of the avoidance task as rings around the critical point, each with a handle that drags its radius.

The critical pair is the robot point nearest an obstacle and that obstacle's point (the witness points), or the
paper's critical control point and the nearest obstacle centre. The pair's colour says what the avoidance does: grey
beyond eps2 (nothing), orange within eps2 (the avoidance task is in the stack), red within eps1 (Algorithm 1 puts
it above the EE task). The magenta arrow is the repulsion acceleration at the critical point (eq. 27), its length
proportional to the magnitude (eq. 23) and capped. The rings lie in the plane of the pair and the world's vertical
(as near as it goes), so the obstacle point sits in their plane: inside a ring means closer than that distance.

With `distances` k > 1 the avoidance acts on the next nearest pairs within eps2 too (issue 21): each is a thinner
segment between its witness points, orange within eps2 and red within eps1, by the distance the controller compares
with them (the state's `pairs` column 1: a self pair near at rest has thresholds of its own).
"""

from __future__ import annotations

import numpy as np
import viser

from app.state_block import Snapshot
from app.ui.commands import Commands
from app.ui.deadband import place, set_points, visibly_different
from app.ui.geometry import matrix_to_quat, polyline
from app.ui.param_handle import ParamHandle

REPULSION_M_PER_UNIT = 0.25  # m of arrow per m/s^2 of repulsion, display only
REPULSION_MAX = 0.25  # m: the longest arrow
REPULSION_DIRECTION_ONLY = 0.1  # m: the arrow's length when the scenario publishes a direction only
EPS_STEP = 0.001  # m: the number field's step (app/ui/params_panel.py)
CLEAR, ACTIVE, CLOSE = (130, 130, 130), (245, 140, 20), (220, 30, 30)  # beyond eps2, within eps2, within eps1
RING_COLORS = {"eps1": CLOSE, "eps2": ACTIVE}
OTHER_PAIR_THICKNESS = 0.005  # m: half the critical pair's, so the critical one stands out
UNIT_CIRCLE = polyline(np.column_stack((np.cos(s := np.linspace(0.0, 2 * np.pi, 65)), np.sin(s), np.zeros(65))))
# where the text goes, so that none covers another or a handle: the distance beyond the obstacle, on the pair's line
# (a leader line from the obstacle point), away from the robot and the target gizmo at its hand; each ring's name
# at the ring's bottom (-x, the handles being at +x), eps1's inside its ring and eps2's outside, so the two never meet
# how far beyond the obstacle (a sphere's far side, else the obstacle point) the distance is written: clear of the
# target gizmo in every arm's first view (tests/browser/test_scene_overlap.py; at 0.04 m it covered the Panda's, its
# critical pair at rest being a finger and link5)
LABEL_GAP = 0.12
RING_LABEL_ANCHORS = {"eps1": "bottom-center", "eps2": "top-center"}


def avoidance_task(snap: Snapshot) -> dict | None:
    """The stack entry of the avoidance task (the first of its kind), None without one."""
    return next((e for e in snap.stack if e.get("kind") == "avoidance"), None)


def critical_pair(snap: Snapshot) -> tuple[np.ndarray, np.ndarray] | None:
    """(robot point, obstacle point) of the critical pair, None without one."""
    if snap.witness is not None and snap.witness_obstacle is not None:
        return snap.witness, snap.witness_obstacle
    C, crit = snap.control_points, snap.active_cp - 1
    O = np.array([o["position"] for o in snap.obstacles], dtype=float).reshape(-1, 3)
    if C is None or not 0 <= crit < len(C) or not len(O):
        return None
    return C[crit], O[int(np.argmin(np.linalg.norm(O - C[crit], axis=1)))]


def other_pairs(snap: Snapshot, eps: dict[str, float]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(robot point, other point, the distance the controller acts on) of each pair beyond the critical one that
    the avoidance acts on within eps2, nearest first (none with one distance, or without the task's thresholds)."""
    rows = snap.pairs
    if rows is None or not eps:
        return []
    out = []
    for row in rows[1:]:
        acted = float(row[1])
        if acted < eps["eps2"]:
            out.append((row[2:5], row[5:8], acted))
    return out


def pair_color(distance: float, eps: dict[str, float]) -> tuple[int, int, int]:
    """What the avoidance does at `distance`: red within eps1, orange within eps2, grey beyond."""
    if eps and distance < eps["eps1"]:
        return CLOSE
    return ACTIVE if eps and distance < eps["eps2"] else CLEAR


def ring_frame(robot_point: np.ndarray, obstacle_point: np.ndarray) -> np.ndarray:
    """The rings' rotation: x across the pair (where the handles are), y along it towards the obstacle, the plane
    as near the vertical as the pair allows."""
    along = obstacle_point - robot_point
    along = along / (np.linalg.norm(along) or 1.0)
    for up in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
        across = up - float(up @ along) * along
        if np.linalg.norm(across) > 1e-3:
            break
    across /= np.linalg.norm(across)
    return np.column_stack((across, along, np.cross(across, along)))


def distance_label_position(snap: Snapshot, robot_point: np.ndarray, obstacle_point: np.ndarray) -> np.ndarray:
    """Where the pair's distance is written: LABEL_GAP beyond the obstacle on the line from the robot point through
    the obstacle point (beyond the sphere whose surface the obstacle point is on, if it is on one)."""
    along = obstacle_point - robot_point
    along = along / (np.linalg.norm(along) or 1.0)
    for obstacle in snap.obstacles:
        centre, radius = np.asarray(obstacle["position"], dtype=float), float(obstacle.get("radius", 0.0))
        if abs(float(np.linalg.norm(obstacle_point - centre)) - radius) < 1e-3:
            # the sphere's far side along the pair's line: the line enters it at the obstacle point
            through = 2.0 * max(float((centre - obstacle_point) @ along), 0.0)
            return obstacle_point + (through + LABEL_GAP) * along
    return obstacle_point + LABEL_GAP * along


def eps_value(position: np.ndarray) -> float:
    """The distance (m, on the number field's steps) a radius handle dragged to `position` means."""
    return round(max(float(position[0]), 0.0) / EPS_STEP) * EPS_STEP


class AvoidanceDrawing:
    def __init__(self, scene: viser.SceneApi, commands: Commands) -> None:
        self.scene = scene
        self.commands = commands
        self.points = scene.add_point_cloud(
            "/control_points", np.zeros((1, 3)), colors=(30, 30, 30), point_size=0.02, visible=False
        )
        self.pair = scene.add_line_segments(
            "/critical", polyline(np.zeros((2, 3))), colors=CLEAR, thickness=0.01, visible=False
        )
        self.ends = scene.add_point_cloud(
            "/critical/ends", np.zeros((2, 3)), colors=CLEAR, point_size=0.03, point_shape="circle"
        )
        self.leader = scene.add_line_segments(
            "/critical/leader", polyline(np.zeros((2, 3))), colors=CLEAR, thickness=1.0, thickness_units="screen"
        )
        self.distance = scene.add_label("/critical/distance", "", anchor="center-center")
        # the other pairs the avoidance acts on (k > 1): segments and their witness points, one colour each
        self.others = scene.add_line_segments(
            "/pairs", polyline(np.zeros((2, 3))), colors=ACTIVE, thickness=OTHER_PAIR_THICKNESS, visible=False
        )
        self.other_ends = scene.add_point_cloud(
            "/pairs/ends", np.zeros((2, 3)), colors=ACTIVE, point_size=0.02, point_shape="circle"
        )
        self._others_drawn: tuple[np.ndarray, list[tuple[int, int, int]]] | None = None
        self.repulsion = scene.add_arrows(
            "/repulsion",
            np.zeros((1, 2, 3)),
            colors=(230, 0, 230),
            shaft_radius=0.006,
            head_radius=0.016,
            head_length=0.03,
            visible=False,
        )
        # `/avoidance` lives as long as the page, hidden without a critical pair (see `PointingCone` for why a
        # top-level node is not removed at a scenario switch); the rings and handles come and go with the task
        self.zone = scene.add_frame("/avoidance", show_axes=False, visible=False)
        self.rings: dict[str, viser.LineSegmentsHandle] = {}
        self.labels: dict[str, viser.LabelHandle] = {}  # each ring's name, at the ring's bottom
        self.handles: dict[str, ParamHandle] = {}
        self._eps_shown: dict[str, float] = {}  # the radius each ring shows
        # the rings, their names and handles show only while the page's "Drag handles" switch is on
        # (app/ui/handle_switch.py): around the critical point they cover the distance and the target gizmo
        self._handles_shown = False
        self._color = CLEAR
        self._drawn: tuple | None = None  # the critical pair, repulsion and distances last drawn

    @staticmethod
    def key(snap: Snapshot) -> tuple:
        task = avoidance_task(snap)
        return (None if task is None else task["name"], snap.controls.get("params", False))

    def rebuild(self, snap: Snapshot) -> None:
        """The rings and their handles, for the stack's avoidance task."""
        self._clear_zone()
        task = avoidance_task(snap)
        if task is None:
            return
        scene = self.scene
        for eps in ("eps1", "eps2"):
            shown = self._handles_shown
            ring = scene.add_line_segments(
                f"/avoidance/{eps}_ring",
                UNIT_CIRCLE,
                colors=RING_COLORS[eps],
                thickness=2.0,
                thickness_units="screen",
                visible=shown,
            )
            # beside the ring, not under it: a ring's scale does not reach its children in viser
            self.labels[eps] = scene.add_label(
                f"/avoidance/{eps}_label", eps, anchor=RING_LABEL_ANCHORS[eps], visible=shown
            )
            self.rings[eps] = ring
            self.handles[eps] = ParamHandle(
                scene,
                f"/avoidance/{eps}",
                self.commands,
                f"{task['name']}.{eps}",
                lambda v: np.array([v, 0.0, 0.0]),
                eps_value,
                scale=0.06,
                movable=snap.controls.get("params", False),
                shown=self._handles_shown,
            )

    def show_handles(self, shown: bool) -> None:
        """Show or hide the eps rings, their names and their arrows."""
        self._handles_shown = shown
        for part in (*self.rings.values(), *self.labels.values()):
            if part.visible != shown:
                part.visible = shown
        for handle in self.handles.values():
            handle.show(shown)

    def update(self, snap: Snapshot) -> None:
        C = snap.control_points
        if (C is not None and len(C) > 0) != self.points.visible:
            self.points.visible = C is not None and len(C) > 0
        if C is not None and len(C):
            set_points(self.points, C)
        pair = critical_pair(snap)
        shown = pair is not None
        if shown != self.pair.visible:
            self.pair.visible = shown
        task = avoidance_task(snap)
        eps = {} if task is None else {k: float(task[k]) for k in ("eps1", "eps2")}
        self._update_zone(snap, pair if task is not None and task.get("enabled", True) else None, eps)
        self._update_others(other_pairs(snap, eps) if pair is not None else [], eps)
        if pair is None:
            if self.repulsion.visible:
                self.repulsion.visible = False
            return
        c, o = pair
        drawn = (c, o, snap.repulsion, tuple(eps.items()))
        if self._drawn is not None and not _visibly_moved(drawn, self._drawn):
            return  # a paused loop or a still arm: nothing a person could see moved
        self._drawn = drawn
        self.pair.points = polyline(np.array([c, o]))
        self.ends.points = np.array([c, o])
        d = float(np.linalg.norm(o - c))
        color = pair_color(d, eps)
        if color != self._color:
            self._color = color
            self.pair.colors = np.tile(np.array(color, dtype=np.uint8), (1, 2, 1))
            self.ends.colors = np.array(color, dtype=np.uint8)
            self.leader.colors = self.pair.colors
        text = f"{d:.3f} m"
        if self.distance.text != text:
            self.distance.text = text
        at = distance_label_position(snap, c, o)
        self.leader.points = polyline(np.array([o, at]))
        self.distance.position = at
        self._update_repulsion(snap, c, o)

    def _update_others(self, pairs: list[tuple[np.ndarray, np.ndarray, float]], eps: dict[str, float]) -> None:
        """The other pairs' segments and witness points, sent only when one moved visibly or changed colour."""
        shown = bool(pairs)
        if shown != self.others.visible:
            self.others.visible = shown
        if not shown:
            self._others_drawn = None
            return
        points = np.array([(c, o) for c, o, _ in pairs], dtype=float)
        colors = [pair_color(d, eps) for _, _, d in pairs]
        drawn = self._others_drawn
        if drawn is not None and drawn[1] == colors and not visibly_different(points, drawn[0]):
            return
        self._others_drawn = (points, colors)
        # one message (the page's frame is atomic): the colours' shape always matches the points'
        rgb = np.array(colors, dtype=np.uint8)
        self.others.colors = np.repeat(rgb[:, None, :], 2, axis=1)
        self.others.points = points
        self.other_ends.colors = np.repeat(rgb, 2, axis=0)
        self.other_ends.points = points.reshape(-1, 3)

    def _update_repulsion(self, snap: Snapshot, c: np.ndarray, o: np.ndarray) -> None:
        if snap.repulsion is not None:
            magnitude = float(np.linalg.norm(snap.repulsion))
            length = min(REPULSION_MAX, REPULSION_M_PER_UNIT * magnitude)
            direction = snap.repulsion / (magnitude or 1.0)
        else:  # direction only: the magnitude is not published
            length, away = REPULSION_DIRECTION_ONLY, c - o
            direction = away / (np.linalg.norm(away) or 1.0)
        shown = length > 0.005
        if shown != self.repulsion.visible:
            self.repulsion.visible = shown
        if shown:
            self.repulsion.points = np.array([[c, c + length * direction]])

    def _update_zone(self, snap: Snapshot, pair: tuple[np.ndarray, np.ndarray] | None, eps: dict[str, float]) -> None:
        """Rings at the critical point; they stay put while one of their handles is dragged."""
        zone = self.zone
        if (pair is not None) != zone.visible:
            zone.visible = pair is not None
        if pair is None:
            return
        if not any(h.dragging for h in self.handles.values()):
            place(zone, pair[0], matrix_to_quat(ring_frame(*pair)))
        for name, value in eps.items():
            if self._eps_shown.get(name) != value:
                self._eps_shown[name] = value
                self.rings[name].scale = value
                self.labels[name].position = (-value, 0.0, 0.0)
            self.handles[name].update(value)

    def _clear_zone(self) -> None:
        """Remove the rings and handles of the last build, keeping `/avoidance`."""
        for handle in self.handles.values():
            handle.remove()
        for part in (*self.labels.values(), *self.rings.values()):
            part.remove()
        self.rings, self.labels, self.handles, self._eps_shown = {}, {}, {}, {}

    def remove(self) -> None:
        self._clear_zone()
        parts = (self.zone, self.points, self.pair, self.ends, self.leader, self.distance, self.repulsion)
        for h in (*parts, self.other_ends, self.others):
            h.remove()


def _visibly_moved(drawn: tuple, before: tuple) -> bool:
    """Whether the critical pair, its repulsion arrow (as drawn, in m) or the thresholds changed visibly."""
    (c, o, r, eps), (c0, o0, r0, eps0) = drawn, before
    arrow = None if r is None else REPULSION_M_PER_UNIT * np.asarray(r)
    arrow0 = None if r0 is None else REPULSION_M_PER_UNIT * np.asarray(r0)
    return eps != eps0 or visibly_different(np.array([c, o]), np.array([c0, o0])) or visibly_different(arrow, arrow0)
