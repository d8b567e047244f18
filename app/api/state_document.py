"""The `/api/state` document (StateOut): built from a snapshot field by field, JSON-safe (NaN and infinities as
null), and rendered once per snapshot for every reader of it."""

from __future__ import annotations

import dataclasses
import json
import math
import weakref
from typing import Any

import numpy as np
from fastapi.responses import Response

from app.loop.liveness import LoopHealth
from app.session_like import SessionLike
from app.state_block import Snapshot
from app.transport import Applied
from tb_core.scenario.simulation import Status


def json_safe(x: Any) -> Any:
    """NaN and infinities become null (strict JSON has no such numbers)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


_STATUS_FIELDS = tuple(f.name for f in dataclasses.fields(Status))


def _plain(x: Any) -> Any:
    """`json_safe` for the values of a status, the common cases first: finite arrays and floats as they are."""
    if isinstance(x, np.ndarray):
        return x.tolist() if np.isfinite(x).all() else json_safe(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, list):  # the task reports
        return [json_safe(vars(r)) for r in x]
    if isinstance(x, tuple):
        return json_safe(x)
    return x


# the document's fields that come from the state block's rare document (app/state_block.py): encoded once per version
_RARE_FIELDS = ("scenario", "description", "dt", "duration", "params", "controls", "path")


def rare_state_of(snap: Snapshot) -> dict[str, Any]:
    """The part of the `/api/state` document that changes only with the scenario, its stack or its parameters."""
    return {
        "scenario": snap.scenario,
        "description": snap.description,
        "dt": snap.dt,
        "duration": snap.duration,
        "params": json_safe(snap.params),
        "controls": snap.controls,
        "path": _plain(snap.status.path),
    }


def live_state_of(snap: Snapshot) -> dict[str, Any]:
    """The rest of the `/api/state` document (with the supervisor's record): the loop's state and the status of the last
    step (built field by field: a generic deep copy of the status cost a millisecond a document)."""
    status = snap.status
    return {
        "paused": snap.paused,
        "finished": snap.finished,
        "speed": _plain(snap.speed),
        "obstacles": json_safe(list(snap.obstacles)),
        "loop": json_safe(vars(snap.loop)),
        "fault": None if snap.fault is None else json_safe(vars(snap.fault)),
        "ghost": None if snap.ghost is None else json_safe(vars(snap.ghost)),
        **{name: _plain(getattr(status, name)) for name in _STATUS_FIELDS if name not in _RARE_FIELDS},
    }


APPLIED_STEP = "X-Applied-Step"  # the header of a command's answer: the first step that ran with the command


def _encode(document: dict[str, Any]) -> bytes:
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode()


class StateDocuments:
    """`/api/state` rendered once per snapshot: every reader of one snapshot (fifty pollers, a command's reply) gets
    the same JSON bytes instead of validating and serialising the document again. Keyed by the snapshot object
    itself and the supervisor's record, the two things the document is made of; the rare fields (an ellipse's path
    is 8 kB of JSON) are encoded once per version of the rare document, which the snapshots of a version share."""

    def __init__(self) -> None:
        self._cache: weakref.WeakKeyDictionary[SessionLike, tuple[Snapshot, LoopHealth, bytes]] = (
            weakref.WeakKeyDictionary()
        )
        self._rare: weakref.WeakKeyDictionary[SessionLike, tuple[tuple[Any, ...], bytes]] = weakref.WeakKeyDictionary()

    def _rare_part(self, session: SessionLike, snap: Snapshot) -> bytes:
        key = (snap.scenario, snap.description, snap.dt, snap.duration, snap.params, snap.controls, snap.status.path)
        cached = self._rare.get(session)
        if cached is None or any(a is not b for a, b in zip(cached[0], key, strict=True)):
            cached = (key, _encode(rare_state_of(snap))[1:-1])
            self._rare[session] = cached
        return cached[1]

    def render(self, session: SessionLike, applied: Applied | None = None) -> Response:
        snap, health = session.snapshot, session.health
        cached = self._cache.get(session)
        if cached is None or cached[0] is not snap or cached[1] != health:
            live = _encode(live_state_of(snap) | {"supervisor": dataclasses.asdict(health)})
            cached = (snap, health, b"{" + self._rare_part(session, snap) + b"," + live[1:])
            self._cache[session] = cached
        headers = None if applied is None else {APPLIED_STEP: str(applied.step)}
        return Response(cached[2], media_type="application/json", headers=headers)


_documents = StateDocuments()


def state(session: SessionLike, applied: Applied | None = None) -> Response:
    """The state document (StateOut), as JSON bytes shared by every request that reads the same snapshot; after a
    command, with the step it took effect at (`APPLIED_STEP`)."""
    return _documents.render(session, applied)
