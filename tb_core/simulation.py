"""The simulation interface shared by the headless runner, the live server and the tests.

A simulation owns a robot, a controller and its state; `step()` runs one control step and records one trace row.
It is single-threaded: the server calls every method from the one thread (by default, the one process) that runs
its control loop, and publishes snapshots of `status()` from there.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tb_core.robot import RobotModel
from tb_core.trace import Trace
from tb_core.validation import finite_number


@dataclass
class TaskStatus:
    """One level of the stack as it is now (top priority first in `Status.tasks`)."""

    name: str
    kind: str  # "equality" or "set-based"
    active: bool
    error: float
    enabled: bool = True


@dataclass
class Status:
    """What a viewer shows of a simulation after a step. Every array is a copy."""

    t: float
    q: np.ndarray
    qdot: np.ndarray
    ee_position: np.ndarray
    ee_rotation: np.ndarray
    target_position: np.ndarray
    target_heading: float | None
    manipulability: float
    manipulability_bounds: tuple[float, ...]
    mode: int
    frozen: tuple[str, ...]
    tasks: list[TaskStatus]
    distances: dict[str, float]
    extras: dict[str, Any] = field(default_factory=dict)


class Simulation(ABC):
    """One scenario running: a robot, a controller, a clock and a trace."""

    name: str
    description: str
    robot: RobotModel
    dt: float
    duration: float

    def __init__(self) -> None:
        self.k = 0
        self.trace = Trace(self.columns, capacity=self.n_steps)

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def n_steps(self) -> int:
        """Rows t_k = k dt for every t_k <= duration (the end point included when it falls on a step)."""
        return int(np.floor(self.duration / self.dt + 1e-9)) + 1

    @property
    @abstractmethod
    def columns(self) -> tuple[str, ...]:
        """Trace column names."""

    @abstractmethod
    def step(self) -> np.ndarray:
        """Advance one control step; record and return the trace row (in `columns` order) of the state before it."""

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial state; the trace is cleared."""

    @abstractmethod
    def status(self) -> Status:
        """A snapshot of the state after the last step."""

    @abstractmethod
    def safe_command(self) -> None:
        """Hold the robot safely after a fault: zero velocity, or braking at the acceleration level, for one step."""

    def _configure(self, config: Mapping[str, Any]) -> None:
        """The fields every scenario file has: name, description, dt and duration."""
        self.name = config["name"]
        self.description = config["description"]
        self.dt = finite_number(config["dt"], "dt", low=1e-6, high=1.0)
        self.duration = finite_number(config["duration"], "duration", low=0.0)

    def run(self, n_steps: int | None = None, progress: Callable[[int], None] | None = None) -> Trace:
        """Step n_steps times (the scenario's duration by default)."""
        n = self.n_steps if n_steps is None else n_steps
        for _ in range(n):
            self.step()
            if progress is not None:
                progress(1)
        return self.trace

    # interactive controls; scenarios that have no such thing raise ValueError with a message naming it
    def set_target(
        self, position: np.ndarray, heading: float | None = None, direction: np.ndarray | None = None
    ) -> None:
        raise ValueError(f"scenario {self.name!r} has no draggable target")

    def obstacles(self) -> list[dict[str, Any]]:
        return []

    def add_obstacle(self, position: np.ndarray, radius: float) -> str:
        raise ValueError(f"scenario {self.name!r} has no movable obstacles")

    def move_obstacle(self, obstacle_id: str, position: np.ndarray | None, radius: float | None = None) -> None:
        raise ValueError(f"scenario {self.name!r} has no movable obstacles")

    def remove_obstacle(self, obstacle_id: str) -> None:
        raise ValueError(f"scenario {self.name!r} has no movable obstacles")

    def params(self) -> dict[str, Any]:
        """Parameters a viewer may change live (name -> current value)."""
        return {}

    def param_choices(self) -> dict[str, tuple[str, ...]]:
        """The allowed values of each parameter that takes a name rather than a number."""
        return {}

    def set_params(self, values: Mapping[str, Any]) -> None:
        if values:
            raise ValueError(f"scenario {self.name!r} has no live parameter {next(iter(values))!r}")

    def configure_tasks(
        self, order: list[str] | None = None, enabled: Mapping[str, bool] | None = None
    ) -> None:
        """Reorder the stack (names, top first) and enable or disable tasks."""
        raise ValueError(f"scenario {self.name!r} has a fixed task stack")


def integrate_joints(
    q: np.ndarray, qdot: np.ndarray, command: np.ndarray, dt: float, acceleration: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, qdot, qddot) after one step of a joint command.

    An acceleration command runs the double integrator q += qdot dt + qddot dt^2 / 2, qdot += qddot dt; a velocity
    command is qdot itself (q += qdot dt) and its qddot is the change of qdot over the step.
    """
    if acceleration:
        return q + qdot * dt + 0.5 * command * dt * dt, qdot + command * dt, command
    return q + command * dt, command, (command - qdot) / dt
