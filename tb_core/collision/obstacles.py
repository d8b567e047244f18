"""The obstacles of a scene: spheres (a radius of 0 is the TPM paper's point obstacle) with ids a viewer can use.

Every controller of a scenario reads the same set; `version` changes with every edit, so that a distance field
syncs its own objects only when something moved.

Each obstacle's velocity is estimated from its moves (a page drag, the API, a stream), time-stamped with the
simulation's clock (`advance`): the displacement since the last move over the time since, low-passed (moves
arrive at 30-100 Hz with jitter), bounded (a faster "move" is a jump to elsewhere, not a motion), and zero once the
obstacle has not moved for `STALE_AFTER`. Both papers consider still obstacles; the controllers use this estimate
to see a sphere approaching an arm at rest (the distance's rate n^T (J qdot - v_obstacle)).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from tb_core.validation import finite_array, finite_number

MAX_OBSTACLES = 8
MAX_RADIUS = 1.0
MAX_SPEED = 2.0  # m/s: a move implying more is a jump (a sphere dropped elsewhere), its velocity zero
STALE_AFTER = 0.1  # s without a move: the obstacle is still (a drag paused, a client gone)
VELOCITY_TIME_CONSTANT = 0.02  # s: the estimate's low-pass, a few of a drag's moves


class Obstacles:
    def __init__(self) -> None:
        self._ids: list[str] = []
        self.centres = np.zeros((0, 3))
        self.radii = np.zeros(0)
        self.velocities = np.zeros((0, 3))  # estimated from the moves (see the module)
        self.now = 0.0  # the simulation's time, which stamps the moves
        self._anchors = np.zeros((0, 3))  # per obstacle, where it was at its last time-stamped move ...
        self._moved_at = np.zeros(0)  # ... and when
        self._moving = False  # whether any velocity is nonzero (the common case, none, costs one test a step)
        self.version = 0
        self._next_id = 0
        self._copied_version = -1  # the version of the set `copy_from` last copied

    def __len__(self) -> int:
        return len(self._ids)

    def items(self) -> Iterator[tuple[str, np.ndarray, float]]:
        for i, oid in enumerate(self._ids):
            yield oid, self.centres[i], float(self.radii[i])

    def as_dicts(self) -> list[dict[str, Any]]:
        return [{"id": oid, "position": p.tolist(), "radius": r} for oid, p, r in self.items()]

    def advance(self, t: float) -> None:
        """The simulation's clock is now `t`: moves from now on are stamped with it; a velocity not refreshed by a
        move within STALE_AFTER is zero. A clock set back (a reset) starts every obstacle's motion afresh."""
        if t < self.now:
            self.velocities = np.zeros_like(self.velocities)
            self._anchors = self.centres.copy()
            self._moved_at = np.full(len(self._ids), -np.inf)
            self._moving = False
        self.now = t
        if self._moving:
            stale = t - self._moved_at > STALE_AFTER
            if stale.any():
                self.velocities = np.where(stale[:, None], 0.0, self.velocities)
                self._moving = bool(np.any(self.velocities))

    def clear(self) -> None:
        self._ids, self.centres, self.radii = [], np.zeros((0, 3)), np.zeros(0)
        self.velocities, self._anchors, self._moved_at = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        self._moving = False
        self._next_id = 0
        self._copied_version = -1
        self.version += 1

    def add(self, position: Any, radius: Any) -> str:
        if len(self._ids) >= MAX_OBSTACLES:
            raise ValueError(f"at most {MAX_OBSTACLES} obstacles")
        pos = finite_array(position, (3,), "obstacle.position")
        rad = finite_number(radius, "obstacle.radius", low=0.0, high=MAX_RADIUS)
        oid = str(self._next_id)
        self._next_id += 1
        self._ids.append(oid)
        self.centres = np.vstack((self.centres, pos))
        self.radii = np.append(self.radii, rad)
        self.velocities = np.vstack((self.velocities, np.zeros(3)))
        self._anchors = np.vstack((self._anchors, pos))
        self._moved_at = np.append(self._moved_at, -np.inf)
        self.version += 1
        return oid

    def _index(self, obstacle_id: str) -> int:
        if obstacle_id not in self._ids:
            raise ValueError(f"unknown obstacle id {obstacle_id!r}; obstacles are {self._ids}")
        return self._ids.index(obstacle_id)

    def move(self, obstacle_id: str, position: Any | None = None, radius: Any | None = None) -> None:
        i = self._index(obstacle_id)
        pos = None if position is None else finite_array(position, (3,), "obstacle.position")
        rad = None if radius is None else finite_number(radius, "obstacle.radius", low=0.0, high=MAX_RADIUS)
        # new arrays, never edits in place: a reader holding the old ones keeps a consistent set
        if pos is not None:
            self.centres = self.centres.copy()
            self.centres[i] = pos
            self._track(i, pos)
        if rad is not None:
            self.radii = self.radii.copy()
            self.radii[i] = rad
        self.version += 1

    def _track(self, i: int, position: np.ndarray) -> None:
        """Obstacle i's velocity after a move to `position` (see the module). Moves within one step (or while the
        clock stands, paused) are one move: the estimate waits for the clock."""
        elapsed = self.now - self._moved_at[i]
        if elapsed <= 0.0:
            return
        velocity = np.zeros(3)
        if elapsed <= STALE_AFTER:
            measured = (position - self._anchors[i]) / elapsed
            if float(np.linalg.norm(measured)) <= MAX_SPEED:
                alpha = 1.0 - np.exp(-elapsed / VELOCITY_TIME_CONSTANT)
                velocity = self.velocities[i] + alpha * (measured - self.velocities[i])
        self.velocities = self.velocities.copy()
        self.velocities[i] = velocity
        self._moving = self._moving or bool(np.any(velocity))
        self._anchors = self._anchors.copy()
        self._anchors[i] = position
        self._moved_at = self._moved_at.copy()
        self._moved_at[i] = self.now

    def copy_from(self, other: Obstacles) -> None:
        """Become what `other` is now, velocities and clock included (a ghost controller sees the robot's scene:
        tb_core/scenario/ghost.py). The arrays are shared, not copied: neither set edits them in place (an edit makes
        new ones). `version` moves on whenever `other` changed since the last copy, so that this set's distance
        fields sync to it."""
        if other.version != self._copied_version:
            self._ids = list(other._ids)
            self.centres, self.radii = other.centres, other.radii
            self.version += 1
            self._copied_version = other.version
        self.velocities, self._anchors, self._moved_at = other.velocities, other._anchors, other._moved_at
        self.now, self._moving = other.now, other._moving

    def remove(self, obstacle_id: str) -> None:
        i = self._index(obstacle_id)
        del self._ids[i]
        self.centres = np.delete(self.centres, i, axis=0)
        self.radii = np.delete(self.radii, i)
        self.velocities = np.delete(self.velocities, i, axis=0)
        self._anchors = np.delete(self._anchors, i, axis=0)
        self._moved_at = np.delete(self._moved_at, i)
        self.version += 1
