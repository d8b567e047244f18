"""The obstacles of a scene: spheres (a radius of 0 is the TPM paper's point obstacle) with ids a viewer can use.

Every controller of a scenario reads the same set; `version` changes with every edit, so that a distance field
syncs its own objects only when something moved.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from tb_core.validation import finite_array, finite_number

MAX_OBSTACLES = 8
MAX_RADIUS = 1.0


class Obstacles:
    def __init__(self) -> None:
        self._ids: list[str] = []
        self.centres = np.zeros((0, 3))
        self.radii = np.zeros(0)
        self.version = 0
        self._next_id = 0

    def __len__(self) -> int:
        return len(self._ids)

    def items(self) -> Iterator[tuple[str, np.ndarray, float]]:
        for i, oid in enumerate(self._ids):
            yield oid, self.centres[i], float(self.radii[i])

    def as_dicts(self) -> list[dict[str, Any]]:
        return [{"id": oid, "position": p.tolist(), "radius": r} for oid, p, r in self.items()]

    def clear(self) -> None:
        self._ids, self.centres, self.radii = [], np.zeros((0, 3)), np.zeros(0)
        self._next_id = 0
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
        if rad is not None:
            self.radii = self.radii.copy()
            self.radii[i] = rad
        self.version += 1

    def remove(self, obstacle_id: str) -> None:
        i = self._index(obstacle_id)
        del self._ids[i]
        self.centres = np.delete(self.centres, i, axis=0)
        self.radii = np.delete(self.radii, i)
        self.version += 1
