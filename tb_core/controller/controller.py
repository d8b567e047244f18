"""The controller: a robot, a stack of task entries, a solver, a level and a stack policy.

`configure` builds the entries' live tasks, describes them to the stepper that runs them (a `StackSetup`; by default
`CompiledStep`: sense, references, policy and solve in one compiled call), and `step` clips the stepper's command to
the joints' limits (the saturation stage, when configured). `step(q, v, dt)` returns a typed record of the step;
integration and trace recording stay in the simulation. `tests/support/phased_step.py` runs the same step phase by
phase in Python, the reference the compiled step is held to.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tb_core.collision import make_proximity
from tb_core.collision.obstacles import Obstacles
from tb_core.controller.compiled_step import CompiledStep
from tb_core.controller.kinds import build
from tb_core.controller.report import StepReport
from tb_core.controller.saturation import Saturation
from tb_core.controller.setup import StackSetup, Stepper
from tb_core.controller.stack_tasks import AvoidanceStackTask, StackTask, manipulability_key
from tb_core.robot.model import RobotModel
from tb_core.scenario import schema as cfg
from tb_core.tasks import ManipulabilityTask, SetBasedTask


class Controller:
    """One controller configuration running on a robot among a scene's obstacles.

    `make_stepper` makes the step's stepper from each configuration's `StackSetup`: the compiled step, or a test's
    reference.
    """

    def __init__(
        self,
        robot: RobotModel,
        config: cfg.ControllerConfig,
        obstacles: Obstacles,
        *,
        ee_frame: str,
        manipulability: tuple[str, list[int], str] | None = None,
        make_stepper: Callable[[StackSetup], Stepper] = CompiledStep,
    ) -> None:
        self.make_stepper = make_stepper
        self.robot = robot
        self.obstacles = obstacles
        self.ee_frame = ee_frame
        self.ee_frame_id = robot.frame_id(ee_frame)
        # the manipulability measure reported every step, (frame, rows, measure), whatever the stack holds
        self.monitor = None
        if manipulability is not None:
            frame, rows, measure = manipulability
            self.monitor = (
                ManipulabilityTask("manipulability", robot, frame, rows=rows, measure=measure),  # type: ignore[arg-type]
                manipulability_key(frame, rows, measure),
            )
        self.configure(config)

    # ------------------------------------------------------------------ configuration
    def configure(self, config: cfg.ControllerConfig) -> None:
        """Make `config` the controller (validated whole first: a bad one raises and changes nothing)."""
        previous = dict(self.__dict__)
        try:
            self._configure(config)
        except Exception:
            # the stack, its distances, its plan and the step's state as they were
            self.__dict__.clear()
            self.__dict__.update(previous)
            raise

    def _configure(self, config: cfg.ControllerConfig) -> None:
        tasks = [build(entry, self.robot, self.ee_frame) for entry in config.stack]
        avoidance = next((t for t in tasks if isinstance(t, AvoidanceStackTask)), None)
        proximity = None
        if avoidance is not None:
            avoidance.set_count(config.distances)
            reuse = getattr(self, "avoidance", None)
            same_points = (
                reuse is not None
                and reuse.entry.control_points == avoidance.entry.control_points
                and reuse.entry.direction_rule == avoidance.entry.direction_rule
            )
            proximity = self.distances if same_points else make_proximity(self.robot, avoidance.entry, self.ee_frame_id)
        self.config = config
        self.tasks: list[StackTask] = tasks
        self.by_name = {t.name: t for t in tasks}
        self.avoidance = avoidance
        # the tasks Algorithm 1, the EE repulsion and the reports single out, by name ("" when absent)
        first = {
            kind: next((t.name for t in tasks if t.kind == kind), "")
            for kind in ("position", "pointing", "manipulability")
        }
        self.position_name = avoidance.entry.ee_task if avoidance is not None else first["position"]
        self.pointing_name, self.manipulability_name = first["pointing"], first["manipulability"]
        self.distances = proximity
        self.saturation = None if config.saturation is None else Saturation(self.robot, config.saturation)
        self.held = held_bounds(tasks)
        self.acceleration = config.level == "acceleration"
        self.with_jdot = self.acceleration and config.jdot == "analytic"
        self.setup = StackSetup(
            self.robot,
            config,
            self.obstacles,
            tasks,
            avoidance,
            proximity,
            self.held,
            self.monitor,
            self.position_name,
            self.pointing_name,
            self.manipulability_name,
            self.acceleration,
            self.with_jdot,
            self.saturation,
        )
        self.stepper = self.make_stepper(self.setup)
        self.reset()

    def reset(self) -> None:
        """Forget the previous step (the backward differences start again from zero, nothing is frozen)."""
        self.stepper.reset()

    # ------------------------------------------------------------------ one step
    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport:
        report = self.stepper.step(q, v, dt)
        report.command = self.saturate(report.command, q, v, dt, report.top_command, report.top_rows)
        return report

    def saturate(
        self,
        command: np.ndarray,
        q: np.ndarray,
        v: np.ndarray,
        dt: float,
        top: np.ndarray | None = None,
        top_rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """The command within the joints' limits (the saturation stage), or as it is without a stage; with the top
        level's own command (and rows), what does not fit is taken from the levels below it, then from the top
        level's joints that cannot give it (see `Saturation.clip`)."""
        if self.saturation is None:
            return command
        return self.saturation.clip(command, q, v, dt, self.acceleration, top, top_rows)

    # ------------------------------------------------------------------ after a fault
    def safe_command(self, v: np.ndarray, q: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        """Hold the robot: with a saturation stage (and q, dt), stop as fast as the limits allow; else brake with the
        null-space damping at the acceleration level, stop at the velocity level."""
        self.reset()
        if self.saturation is not None and q is not None and dt is not None:
            return self.saturation.stop(q, v, dt, self.acceleration)
        if self.acceleration:
            return -self.config.null_space_damping * v
        return np.zeros(self.robot.nv)


def held_bounds(tasks: list[StackTask]) -> dict[str, SetBasedTask]:
    """Per set-based task with a hysteresis h, its twin with the bounds moved h inside the set: the bounds the mode
    selection uses while the task is frozen (config._Entry.hysteresis)."""
    held = {}
    for t in tasks:
        h = t.entry.hysteresis
        if t.role != "set-based" or h <= 0:
            continue
        for sb in t.set_based_tasks():
            if not sb.lower + h < sb.upper - h:
                raise ValueError(f"{t.name}: hysteresis {h} leaves no set inside [{sb.lower}, {sb.upper}]")
            held[sb.name] = SetBasedTask(sb.task, sb.lower + h, sb.upper - h, name=sb.name, gain=sb.gain)
    return held
