"""The viser page: scene and panel drawn from the session's snapshots at display rate, in a thread of its own.

Every control sends a command to the session (`Session.call`) and shows the loop's answer; nothing here touches
the simulation. All browsers share the scene and the panel (`server.scene`, `server.gui`), so a drag or a click in
one is seen in all. Scenario-dependent parts (robot, tasks, parameters, plots) are rebuilt when the scenario or its
set of tasks, parameters or obstacles changes.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any

import numpy as np
import pinocchio as pin
import trimesh
import viser
import viser.uplot

from app.api import is_interactive, placement_order
from app.session import Session, SessionError, Snapshot
from tb_core import scenarios
from tb_core.robot import RobotModel
from tb_core.trace import rows_to_csv

log = logging.getLogger(__name__)

FRAME_HZ = 30.0
PLOT_EVERY = 3  # frames between plot updates (10 Hz)
PLOT_SECONDS = 15.0
TRAIL_POINTS = 300
ELLIPSOID_SCALE = 0.15  # m per unit singular value of the EE position Jacobian, for display only
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f")
EPS_NAMES = ("eps1", "eps2", "eps_ee")
# the swimming manipulator's four cases of the set-based paper: (sigma_a enabled, sigma_b enabled)
PAPER_CASES = {"case 1": (False, False), "case 2": (False, True), "case 3": (True, False), "case 4": (True, True)}


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    return pin.Quaternion(float(wxyz[0]), float(wxyz[1]), float(wxyz[2]), float(wxyz[3])).normalized().matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(np.asarray(R, dtype=float))
    return np.array([q.w, q.x, q.y, q.z])


def rotation_from_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is `axis` (the cone's axis)."""
    z = np.asarray(axis, dtype=float)
    z = z / (np.linalg.norm(z) or 1.0)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def polyline(points: np.ndarray) -> np.ndarray:
    """Consecutive point pairs (N-1, 2, 3) of a polyline, for add_line_segments."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        p = np.zeros((2, 3))
    return np.stack((p[:-1], p[1:]), axis=1)


class _RobotDrawing:
    """Capsules of the URDF collision cylinders, placed from the snapshot's pinocchio configuration."""

    def __init__(self, scene: viser.SceneApi, snap: Snapshot) -> None:
        root = snap.root if snap.root in ("fixed", "planar", "freeflyer") else "fixed"
        self.robot = RobotModel.from_urdf(snap.urdf_path, root=root)  # type: ignore[arg-type]
        model = self.robot.model
        self.geom = pin.buildGeomFromUrdf(model, snap.urdf_path, pin.GeometryType.COLLISION)
        self.geom_data = self.geom.createData()
        self.handles = []
        for i, obj in enumerate(self.geom.geometryObjects):
            radius = float(getattr(obj.geometry, "radius", 0.03))
            length = 2.0 * float(getattr(obj.geometry, "halfLength", 0.0))
            mesh = trimesh.creation.capsule(height=length, radius=radius, count=[10, 10])
            color = (230, 180, 30) if i % 2 == 0 else (240, 130, 40)
            self.handles.append(scene.add_mesh_simple(f"/robot/g{i}", mesh.vertices, mesh.faces, color=color,
                                                      cast_shadow=False, receive_shadow=False))  # fmt: skip
        self.robot.update(snap.q_pin)
        # the EE frame: the frame at the reported EE position (the last one when several coincide)
        dists = [np.linalg.norm(self.robot.data.oMf[f].translation - snap.ee_position) for f in range(model.nframes)]
        self.ee_frame = int(len(dists) - 1 - int(np.argmin(dists[::-1])))

    def update(self, q_pin: np.ndarray) -> np.ndarray:
        """Place the capsules; return the 3 x nv linear Jacobian of the EE (for the manipulability ellipsoid)."""
        self.robot.update(q_pin)
        pin.updateGeometryPlacements(self.robot.model, self.robot.data, self.geom, self.geom_data)
        for handle, placement in zip(self.handles, self.geom_data.oMg, strict=True):
            handle.position = placement.translation
            handle.wxyz = matrix_to_quat(placement.rotation)
        return self.robot.frame(self.ee_frame).jacobian[:3]

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


class UI:
    """The page of one session."""

    def __init__(self, server: viser.ViserServer, session: Session) -> None:
        self.server = server
        self.session = session
        self.scene = server.scene
        self.gui = server.gui
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._send_lock = threading.Lock()
        self._dragging: set[str] = set()
        self._built: dict[str, Any] = {}  # the keys the scenario-dependent parts were built for
        self._dynamic: dict[str, list[Any]] = {"tasks": [], "params": [], "plots": [], "obstacles": []}
        self._obstacle_gizmos: dict[str, viser.TransformControlsHandle] = {}
        self._robot: _RobotDrawing | None = None
        self._history: deque[tuple[float, ...]] = deque()
        self._ee_trail: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._target_trail: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._last_t = -1.0
        self._frame_count = 0
        self._build_static()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="tb-ui", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        period = 1.0 / FRAME_HZ
        next_t = time.perf_counter()
        last_seq = -1
        while not self._stop.is_set():
            snap = self.session.snapshot
            if snap.seq != last_seq:
                last_seq = snap.seq
                try:
                    self._frame(snap)
                except Exception:  # a drawing problem must not stop the page
                    log.exception("UI frame failed")
            next_t = max(next_t + period, time.perf_counter())
            self._stop.wait(max(0.0, next_t - time.perf_counter()))

    # ------------------------------------------------------------------ commands
    def _send(self, client: viser.ClientHandle | None, op: str, **kwargs: Any) -> bool:
        """Send a command; show a rejection to the browser that asked."""
        try:
            with self._send_lock:
                self.session.call(op, timeout=30.0 if op == "scenario" else None, **kwargs)
            return True
        except (ValueError, SessionError) as exc:
            log.info("UI command %s rejected: %s", op, exc)
            if client is not None:
                client.add_notification(title=f"{op} rejected", body=str(exc), color="red", auto_close_seconds=6.0)
            return False

    # ------------------------------------------------------------------ static panel
    def _build_static(self) -> None:
        gui, snap = self.gui, self.session.snapshot
        gui.configure_theme(show_share_button=False, control_width="large")
        self.scene.set_up_direction("+z")
        self.scene.add_grid("/grid", width=6.0, height=6.0, cell_size=0.25, section_size=1.0)
        names = scenarios.scenario_names()
        ordered = [n for n in names if is_interactive(n)] + [n for n in names if not is_interactive(n)]
        self.scenario = gui.add_dropdown("Scenario", ordered, initial_value=snap.scenario)

        @self.scenario.on_update
        def _(event: viser.GuiEvent) -> None:
            if self.scenario.value != self.session.snapshot.scenario:
                self._send(event.client, "scenario", name=self.scenario.value)

        buttons = {}
        for label, op in (("Run", "resume"), ("Pause", "pause"), ("Step", "step"), ("Reset", "reset")):
            buttons[label] = gui.add_button(label)
            buttons[label].on_click(lambda event, op=op: self._send(event.client, op))
        self.speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)

        @self.speed.on_update
        def _(event: viser.GuiEvent) -> None:
            if abs(self.speed.value - self.session.snapshot.speed) > 1e-9:
                self._send(event.client, "speed", factor=float(self.speed.value))

        self.download = gui.add_button("Download trace (CSV)")

        @self.download.on_click
        def _(event: viser.GuiEvent) -> None:
            try:
                columns, data = self.session.call("trace", timeout=30.0)
            except (ValueError, SessionError) as exc:
                log.warning("trace download failed: %s", exc)
                return
            if event.client is not None:
                event.client.send_file_download(f"{self.session.snapshot.scenario}.csv",
                                                rows_to_csv(columns, data).encode())  # fmt: skip

        self.status_md = gui.add_markdown("")
        self.tasks_folder = gui.add_folder("Task stack (top priority first)")
        with self.tasks_folder:
            self.tasks_md = gui.add_markdown("")
        self.params_folder = gui.add_folder("Parameters", expand_by_default=False)
        self.obstacles_folder = gui.add_folder("Obstacles", expand_by_default=False)
        with self.obstacles_folder:
            self.obstacle_radius = gui.add_number("Radius (m)", initial_value=0.05, min=0.005, max=1.0, step=0.005)
            self.obstacle_select = gui.add_dropdown("Selected obstacle", ("none",))
            add, remove = gui.add_button("Add obstacle"), gui.add_button("Remove obstacle")
        add.on_click(self._add_obstacle)
        remove.on_click(self._remove_obstacle)

        @self.obstacle_radius.on_update
        def _(event: viser.GuiEvent) -> None:
            chosen = self.obstacle_select.value
            current = {str(o.get("id")): o for o in self.session.snapshot.obstacles}
            if chosen in current and abs(float(current[chosen].get("radius", 0.0)) - self.obstacle_radius.value) > 1e-9:
                self._send(event.client, "move_obstacle", id=chosen, position=None,
                           radius=float(self.obstacle_radius.value))  # fmt: skip

        self.plots_folder = gui.add_folder("Live plots")

        # scene parts present in every scenario
        self.ee_frame = self.scene.add_frame("/ee", axes_length=0.1, axes_radius=0.006)
        self.target_marker = self.scene.add_icosphere("/target_marker", radius=0.025, color=(220, 40, 40),
                                                      cast_shadow=False)  # fmt: skip
        self.ee_trail = self.scene.add_line_segments("/ee_trail", polyline(np.zeros((2, 3))), colors=(40, 120, 220),
                                                     thickness=0.008)  # fmt: skip
        self.path = self.scene.add_line_segments("/path", polyline(np.zeros((2, 3))), colors=(220, 40, 40),
                                                 thickness=0.006)  # fmt: skip
        self.ellipse = self.scene.add_line_segments("/ellipse", polyline(np.zeros((2, 3))), colors=(60, 160, 60),
                                                    thickness=0.008, visible=False)  # fmt: skip
        self.ellipsoid = self.scene.add_icosphere("/ellipsoid", radius=1.0, color=(60, 160, 60), opacity=0.35,
                                                  subdivisions=2, cast_shadow=False, visible=False)  # fmt: skip
        self.cps = self.scene.add_point_cloud("/control_points", np.zeros((1, 3)), colors=(30, 30, 30),
                                              point_size=0.02, visible=False)  # fmt: skip
        self.critical = self.scene.add_line_segments("/critical", polyline(np.zeros((2, 3))), colors=(230, 0, 0),
                                                     thickness=0.012, visible=False)  # fmt: skip
        self.repulsion = self.scene.add_arrows("/repulsion", np.zeros((1, 2, 3)), colors=(230, 0, 230),
                                               shaft_radius=0.004, head_radius=0.01, head_length=0.02,
                                               visible=False)  # fmt: skip
        self.cone: viser.MeshHandle | None = None
        self._cone_angle = math.nan
        self.target = self.scene.add_transform_controls("/target", scale=0.3, visible=False)
        self.target.on_update(self._on_target)

    # ------------------------------------------------------------------ scenario-dependent parts
    def _rebuild(self, snap: Snapshot) -> None:
        keys = {
            "scenario": snap.scenario,
            "tasks": tuple(t["name"] for t in snap.tasks),
            "params": tuple(sorted(snap.params)),
            "obstacles": tuple(str(o.get("id")) for o in snap.obstacles),
            "qdot": len(snap.qdot),
        }
        changed = {k for k, v in keys.items() if self._built.get(k) != v}
        if not changed:
            return
        new_scenario = "scenario" in changed
        if new_scenario:
            if self._robot is not None:
                self._robot.remove()
            self._robot = _RobotDrawing(self.scene, snap)
            self._frame_camera(snap)
            self._history.clear()
            self._ee_trail.clear()
            self._target_trail.clear()
            if self.scenario.value != snap.scenario:
                self.scenario.value = snap.scenario  # the callback sees it equal to the snapshot: no command
            planar = snap.root == "planar"
            self.target.remove()
            self.target = self.scene.add_transform_controls(
                "/target", scale=0.5 if planar else 0.25, active_axes=(True, True, not planar),
                disable_rotations=False, visible=snap.capabilities.get("target", False),
                position=snap.target_position, wxyz=self._target_wxyz(snap),
            )  # fmt: skip
            self.target.on_update(self._on_target)
        if new_scenario or "tasks" in changed:
            self._build_tasks(snap)
        if new_scenario or "params" in changed:
            self._build_params(snap)
        if new_scenario or "obstacles" in changed:
            self._build_obstacles(snap)
        if new_scenario or "tasks" in changed or "params" in changed or "qdot" in changed:
            self._build_plots(snap)
        self._built = keys

    def _frame_camera(self, snap: Snapshot) -> None:
        """Point every browser's camera (and the initial one of browsers to come) at the new robot."""
        base = self._robot.robot.data.oMi[1].translation if self._robot is not None else np.zeros(3)
        look_at = 0.5 * (np.asarray(base) + snap.ee_position)
        reach = max(0.6, float(np.linalg.norm(snap.ee_position - base)))
        position = look_at + reach * np.array([1.0, -1.4, 1.1])
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            # position first: the browser keeps its orbit offset when only the look-at point changes
            client.camera.position = position
            client.camera.look_at = look_at

    def _clear(self, part: str) -> None:
        for handle in self._dynamic[part]:
            handle.remove()
        self._dynamic[part] = []

    def _build_tasks(self, snap: Snapshot) -> None:
        self._clear("tasks")
        if not snap.capabilities.get("tasks"):
            return
        gui, names = self.gui, [t["name"] for t in snap.tasks]
        with self.tasks_folder:
            if {"sigma_a", "sigma_b"} <= set(names):
                cases = gui.add_button_group("Paper case", tuple(PAPER_CASES))
                cases.on_click(lambda event: self._paper_case(event, event.target.value))
                self._dynamic["tasks"].append(cases)
            for task in snap.tasks:
                box = gui.add_checkbox(f"enable {task['name']}", initial_value=bool(task.get("enabled", True)))
                box.on_update(lambda event, name=task["name"], box=box: self._toggle_task(event, name, box.value))
                self._dynamic["tasks"].append(box)
            select = gui.add_dropdown("Selected task", tuple(names))
            moves = gui.add_button_group("Move", ("up", "down", "high", "low"))
            moves.on_click(lambda event: self._move_task(event, select.value, event.target.value))
            self._dynamic["tasks"] += [select, moves]

    def _paper_case(self, event: viser.GuiEvent, case: str) -> None:
        sigma_a, sigma_b = PAPER_CASES[case]
        self._send(event.client, "configure_tasks", order=None, enabled={"sigma_a": sigma_a, "sigma_b": sigma_b})

    def _toggle_task(self, event: viser.GuiEvent, name: str, value: bool) -> None:
        current = {t["name"]: bool(t.get("enabled", True)) for t in self.session.snapshot.tasks}
        if current.get(name) != value:
            self._send(event.client, "configure_tasks", order=None, enabled={name: value})

    def _move_task(self, event: viser.GuiEvent, name: str, how: str) -> None:
        stack = list(self.session.snapshot.tasks)
        order = [t["name"] for t in stack]
        if name not in order:
            return
        if how in ("high", "low"):
            order = placement_order(stack, {name: how})
        else:
            i = order.index(name)
            j = max(0, i - 1) if how == "up" else min(len(order) - 1, i + 1)
            order[i], order[j] = order[j], order[i]
        self._send(event.client, "configure_tasks", order=order, enabled=None)

    def _build_params(self, snap: Snapshot) -> None:
        self._clear("params")
        gui = self.gui
        with self.params_folder:
            for name, value in snap.params.items():
                if isinstance(value, bool):
                    handle: Any = gui.add_checkbox(name, initial_value=value)
                elif name.startswith("half_angle"):
                    top = 90.0 if name.endswith("deg") else math.pi / 2
                    handle = gui.add_slider(name, min=0.0, max=top, step=top / 180, initial_value=float(value))
                elif isinstance(value, int | float):
                    handle = gui.add_number(name, initial_value=float(value), step=0.001)
                elif isinstance(value, str):
                    options = tuple(dict.fromkeys((value, *snap.param_choices.get(name, ()))))
                    handle = gui.add_dropdown(name, options, initial_value=value)
                else:
                    continue
                handle.on_update(lambda event, name=name, handle=handle: self._set_param(event, name, handle))
                self._dynamic["params"].append(handle)

    def _set_param(self, event: viser.GuiEvent, name: str, handle: Any) -> None:
        value = handle.value
        current = self.session.snapshot.params.get(name)
        if value == current:
            return
        if not self._send(event.client, "set_params", values={name: value}):
            handle.value = current  # rejected: show the value that holds

    def _build_obstacles(self, snap: Snapshot) -> None:
        self._clear("obstacles")
        self._obstacle_gizmos = {}
        movable = snap.capabilities.get("obstacles", False)
        for obs in snap.obstacles:
            oid = str(obs.get("id"))
            gizmo = self.scene.add_transform_controls(f"/obstacles/{oid}", scale=0.15, disable_rotations=True,
                                                      disable_sliders=True, visible=True,
                                                      position=np.asarray(obs["position"], dtype=float),
                                                      fixed=not movable)  # fmt: skip
            radius = max(float(obs.get("radius", 0.0)), 0.015)
            sphere = self.scene.add_icosphere(f"/obstacles/{oid}/sphere", radius=radius, color=(120, 120, 230),
                                              opacity=0.6, cast_shadow=False)  # fmt: skip
            if movable:
                gizmo.on_update(lambda event, oid=oid: self._on_obstacle(event, oid))
            self._obstacle_gizmos[oid] = gizmo
            self._dynamic["obstacles"] += [sphere, gizmo]
        ids = tuple(self._obstacle_gizmos) or ("none",)
        self.obstacle_select.options = ids
        self.obstacles_folder.visible = movable

    def _build_plots(self, snap: Snapshot) -> None:
        self._clear("plots")
        gui, empty = self.gui, (np.zeros(2),)
        self._plots: dict[str, tuple[viser.GuiUplotHandle, list[str]]] = {}

        def plot(key: str, title: str, labels: list[str], dashed: int = 0) -> None:
            # the last `dashed` series are reference lines (bounds, eps)
            series = [viser.uplot.Series(label="t (s)")]
            for i, label in enumerate(labels):
                ref = i >= len(labels) - dashed
                series.append(viser.uplot.Series(label=label, stroke=COLORS[i % len(COLORS)], width=1.5,
                                                 **({"dash": (6.0, 4.0)} if ref else {})))  # fmt: skip
            with self.plots_folder:
                handle = gui.add_uplot(empty * (len(labels) + 1), tuple(series), title=title, aspect=2.0,
                                       scales={"x": viser.uplot.Scale(time=False)})  # fmt: skip
            self._plots[key] = (handle, labels)
            self._dynamic["plots"].append(handle)

        bounds = [f"bound {i + 1}" for i in range(len(snap.manipulability_bounds))]
        if math.isfinite(snap.manipulability) or bounds:
            plot("manip", "manipulability", ["manipulability", *bounds], dashed=len(bounds))
        if snap.distances:
            eps = [k for k in EPS_NAMES if isinstance(snap.params.get(k), int | float)]
            dist = [k for k in ("d_minimal", "d_min_ee") if k in snap.distances]
            plot("dist", "distances (m)", [*dist, *eps], dashed=len(eps))
        if snap.tasks:
            plot("errors", "task errors", [t["name"] for t in snap.tasks])
        plot("qdot", "joint velocities", [f"v{i + 1}" for i in range(len(snap.qdot))])
        plot("mode", "mode timeline", ["mode", "frozen tasks", "fault", "active control point"])

    # ------------------------------------------------------------------ interaction callbacks
    def _target_wxyz(self, snap: Snapshot) -> np.ndarray:
        if snap.target_heading is not None:
            h = snap.target_heading
            return np.array([math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)])
        direction = self._pointing_direction(snap)
        if direction is not None:
            return matrix_to_quat(rotation_from_z(direction))
        return matrix_to_quat(snap.ee_rotation)

    @staticmethod
    def _pointing_direction(snap: Snapshot) -> np.ndarray | None:
        direction = snap.extras.get("pointing_direction", snap.extras.get("target_direction"))
        return None if direction is None else np.asarray(direction, dtype=float)

    @staticmethod
    def _half_angle(snap: Snapshot) -> float | None:
        """The pointing cone's half-angle in radians, from the parameters or the extras."""
        for source in (snap.params, snap.extras):
            if isinstance(source.get("half_angle_deg"), int | float):
                return math.radians(float(source["half_angle_deg"]))
            if isinstance(source.get("half_angle"), int | float):
                return float(source["half_angle"])
        return None

    def _on_target(self, event: viser.TransformControlsEvent) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._dragging.add("target")
        snap = self.session.snapshot
        pos = np.asarray(self.target.position, dtype=float)
        R = quat_to_matrix(np.asarray(self.target.wxyz))
        if snap.root == "planar":
            self._send(event.client, "set_target", position=[float(pos[0]), float(pos[1])],
                       heading=float(math.atan2(R[1, 0], R[0, 0])))  # fmt: skip
        else:
            self._send(event.client, "set_target", position=pos.tolist(), direction=R[:, 2].tolist())
        if phase == "end":
            self._dragging.discard("target")

    def _on_obstacle(self, event: viser.TransformControlsEvent, oid: str) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._dragging.add(oid)
        gizmo = self._obstacle_gizmos.get(oid)
        if gizmo is not None:
            self.obstacle_select.value = oid
            self._send(event.client, "move_obstacle", id=oid, position=np.asarray(gizmo.position).tolist())
        if phase == "end":
            self._dragging.discard(oid)

    def _add_obstacle(self, event: viser.GuiEvent) -> None:
        snap = self.session.snapshot
        position = np.asarray(snap.target_position, dtype=float) + np.array([0.0, 0.0, 0.25])
        self._send(event.client, "add_obstacle", position=position.tolist(), radius=float(self.obstacle_radius.value))

    def _remove_obstacle(self, event: viser.GuiEvent) -> None:
        chosen = self.obstacle_select.value
        if chosen in self._obstacle_gizmos:
            self._send(event.client, "remove_obstacle", id=chosen)

    # ------------------------------------------------------------------ one display frame
    def _frame(self, snap: Snapshot) -> None:
        self._rebuild(snap)
        if snap.t < self._last_t:  # reset: start the plots and trails again
            self._history.clear()
            self._ee_trail.clear()
            self._target_trail.clear()
        self._last_t = snap.t
        self._frame_count += 1
        self._record(snap)
        with self.server.atomic():
            self._draw_scene(snap)
            if self._frame_count % PLOT_EVERY == 0:
                self._draw_panel(snap)
                self._draw_plots()

    def _record(self, snap: Snapshot) -> None:
        params = snap.params
        fault = 1.0 if snap.fault is not None and snap.fault.active else 0.0
        row = (
            snap.t, snap.manipulability, *snap.manipulability_bounds,
            snap.distances.get("d_minimal", math.nan), snap.distances.get("d_min_ee", math.nan),
            *(float(params[k]) if isinstance(params.get(k), int | float) else math.nan for k in EPS_NAMES),
            *(t["error"] for t in snap.tasks), *snap.qdot.tolist(),
            float(snap.mode), float(len(snap.frozen)), fault, float(snap.distances.get("active_cp", math.nan)),
        )  # fmt: skip
        if self._history and len(self._history[-1]) != len(row):
            self._history.clear()  # the stack or the parameters changed shape: the plots were rebuilt
        if self._history and self._history[-1][0] == snap.t:
            return
        self._history.append(row)
        while self._history and self._history[0][0] < snap.t - PLOT_SECONDS:
            self._history.popleft()
        self._ee_trail.append(snap.ee_position.copy())
        self._target_trail.append(np.asarray(snap.target_position, dtype=float).copy())

    def _draw_scene(self, snap: Snapshot) -> None:
        assert self._robot is not None
        J = self._robot.update(snap.q_pin)
        self.ee_frame.position = snap.ee_position
        self.ee_frame.wxyz = matrix_to_quat(snap.ee_rotation)
        self.target_marker.position = snap.target_position
        if "target" not in self._dragging and self.target.visible:
            if np.linalg.norm(np.asarray(self.target.position) - snap.target_position) > 1e-6:
                self.target.position = snap.target_position
            if snap.target_heading is not None:
                wxyz = self._target_wxyz(snap)
                if abs(abs(float(np.dot(wxyz, self.target.wxyz))) - 1.0) > 1e-9:
                    self.target.wxyz = wxyz
        if len(self._ee_trail) >= 2:
            self.ee_trail.points = polyline(np.array(self._ee_trail))
        path = snap.extras.get("path")
        points = np.asarray(path, dtype=float) if path is not None else np.array(self._target_trail)
        if len(points) >= 2:
            self.path.points = polyline(points)
        self._draw_manipulability(snap, J)
        self._draw_obstacles_and_points(snap)
        self._draw_cone(snap)

    def _draw_manipulability(self, snap: Snapshot, J: np.ndarray) -> None:
        if snap.root == "planar":
            # the EE velocity ellipse in the plane: J_xy J_xy^T (set-based paper, manipulability of the EE)
            w, V = np.linalg.eigh(J[:2] @ J[:2].T)
            s = np.linspace(0.0, 2 * np.pi, 49)
            axes = V * (ELLIPSOID_SCALE * np.sqrt(np.maximum(w, 0.0)))
            ring = (axes @ np.vstack((np.cos(s), np.sin(s)))).T
            pts = np.column_stack((ring, np.zeros(len(s)))) + snap.ee_position
            self.ellipse.points = polyline(pts)
            self.ellipse.visible = True
            self.ellipsoid.visible = False
        else:
            w, V = np.linalg.eigh(J @ J.T)
            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]
            self.ellipsoid.position = snap.ee_position
            self.ellipsoid.wxyz = matrix_to_quat(V)
            self.ellipsoid.scale = tuple(float(x) for x in ELLIPSOID_SCALE * np.sqrt(np.maximum(w, 1e-8)))
            self.ellipsoid.visible = True
            self.ellipse.visible = False

    def _draw_obstacles_and_points(self, snap: Snapshot) -> None:
        for obs in snap.obstacles:
            oid = str(obs.get("id"))
            gizmo = self._obstacle_gizmos.get(oid)
            if gizmo is not None and oid not in self._dragging:
                p = np.asarray(obs["position"], dtype=float)
                if np.linalg.norm(np.asarray(gizmo.position) - p) > 1e-6:
                    gizmo.position = p
        # the critical point and its nearest obstacle point: the witness pair (lwr-teleop), or the critical one
        # of the control points and the nearest obstacle centre (the paper's fixed control points)
        cps = snap.extras.get("control_points")
        C = np.asarray(cps, dtype=float).reshape(-1, 3) if cps else np.zeros((0, 3))
        witness, other = snap.extras.get("witness"), snap.extras.get("witness_obstacle")
        self.cps.visible = len(C) > 0
        if len(C):
            self.cps.points = C
        pair = None
        if witness is not None and other is not None:
            pair = np.asarray(witness, dtype=float), np.asarray(other, dtype=float)
        else:
            crit = int(snap.extras.get("critical", -1))
            O = np.array([o["position"] for o in snap.obstacles], dtype=float).reshape(-1, 3)
            if 0 <= crit < len(C) and len(O):
                pair = C[crit], O[int(np.argmin(np.linalg.norm(O - C[crit], axis=1)))]
        self.critical.visible = self.repulsion.visible = pair is not None
        if pair is not None:
            c, nearest = pair
            self.critical.points = polyline(np.array([c, nearest]))
            rep = snap.extras.get("repulsion")
            if rep is not None:
                vec = np.asarray(rep, dtype=float).reshape(3)
            else:  # direction only: the magnitude is not published
                away = c - nearest
                vec = 0.1 * away / (np.linalg.norm(away) or 1.0)
            self.repulsion.points = np.array([[c, c + vec]])

    def _draw_cone(self, snap: Snapshot) -> None:
        half, direction = self._half_angle(snap), self._pointing_direction(snap)
        if half is None or snap.root == "planar":
            if self.cone is not None:
                self.cone.visible = False
            return
        if self.cone is None or half != self._cone_angle:
            if self.cone is not None:
                self.cone.remove()
            height = 0.2
            mesh = trimesh.creation.cone(radius=height * math.tan(min(half, 1.4)), height=height, sections=24)
            verts = np.array(mesh.vertices)
            verts[:, 2] = height - verts[:, 2]  # apex at the origin, opening along +z
            self.cone = self.scene.add_mesh_simple("/cone", verts, mesh.faces, color=(250, 200, 60), opacity=0.35,
                                                   side="double", cast_shadow=False)  # fmt: skip
            self._cone_angle = half
        axis = direction if direction is not None else quat_to_matrix(self.target.wxyz)[:, 2]
        self.cone.position = snap.ee_position
        self.cone.wxyz = matrix_to_quat(rotation_from_z(axis))
        self.cone.visible = True

    def _draw_panel(self, snap: Snapshot) -> None:
        lp = snap.loop
        state = "finished" if snap.finished else "paused" if snap.paused else "running"
        fault = "none"
        if snap.fault is not None:
            fault = (f"**ACTIVE** (holding safe command): {snap.fault.message}" if snap.fault.active
                     else f"cleared (last: {snap.fault.message})")  # fmt: skip
        frozen = ", ".join(snap.frozen) or "none"
        self.status_md.content = (
            f"**{snap.scenario}** · t = {snap.t:.2f} s · {state} · speed {snap.speed:g}×  \n"
            f"**loop** {lp.rate_hz:.0f} Hz (target {lp.target_hz:.0f}) · step {lp.step_us_median:.0f} µs median, "
            f"{lp.step_us_p99:.0f} µs p99 · period error p99 {lp.period_error_us_p99:.0f} µs · "
            f"overruns {lp.overruns}  \n"
            f"**mode** {snap.mode} · frozen set-based tasks: {frozen}  \n"
            f"**fault** {fault}"
        )  # fmt: skip
        rows = ["| # | task | kind | active | error |", "|---|---|---|---|---|"]
        for i, t in enumerate(snap.tasks):
            enabled = "" if t.get("enabled", True) else " (disabled)"
            rows.append(f"| {i + 1} | {t['name']}{enabled} | {t['kind']} | {'yes' if t['active'] else 'no'} | "
                        f"{t['error']:.4g} |")  # fmt: skip
        self.tasks_md.content = "\n".join(rows)
        # show changes made elsewhere (API, other browsers); the callbacks see them equal to the snapshot
        if abs(self.speed.value - snap.speed) > 1e-9 and 0.1 <= snap.speed <= 4.0:
            self.speed.value = snap.speed
        for handle in self._dynamic["params"]:
            value = snap.params.get(handle.label)
            if value is not None and handle.value != value:
                handle.value = value

    def _draw_plots(self) -> None:
        if len(self._history) < 2 or not self._plots:
            return
        H = np.array(self._history, dtype=float)
        snap = self.session.snapshot
        nb, nt, nq = len(snap.manipulability_bounds), len(snap.tasks), len(snap.qdot)
        if H.shape[1] != 1 + 1 + nb + 2 + 3 + nt + nq + 4:
            return  # a row from before a rebuild: the next frames will match
        t = H[:, 0]
        col = 1
        manip, col = H[:, col : col + 1 + nb], col + 1 + nb
        dist, col = H[:, col : col + 2], col + 2
        eps, col = H[:, col : col + 3], col + 3
        errors, col = H[:, col : col + nt], col + nt
        qdot, col = H[:, col : col + nq], col + nq
        mode = H[:, col : col + 4]
        eps_by_name = dict(zip(EPS_NAMES, eps.T, strict=True))
        dist_by_name = dict(zip(("d_minimal", "d_min_ee"), dist.T, strict=True))
        columns = {
            "manip": list(manip.T),
            "dist": None,
            "errors": list(errors.T),
            "qdot": list(qdot.T),
            "mode": list(mode.T),
        }
        for key, (handle, labels) in self._plots.items():
            cols = columns[key]
            if key == "dist":
                cols = [dist_by_name.get(label, eps_by_name.get(label)) for label in labels]
            handle.data = (t, *cols)
