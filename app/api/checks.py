"""The checks of a request against the session's state before it reaches the loop: parameters against their
schema fields, a target's reach and direction, an obstacle's place in the scene."""

from __future__ import annotations

import copy
import math
from typing import Annotated, Any

from fastapi import HTTPException
from pydantic import TypeAdapter, ValidationError

from app.api.models import MAX_NAMED, MAX_PARAMS, SCENE_SCALE, TargetIn
from app.session_like import SessionLike
from app.state_block import Snapshot
from tb_core.controller import policy as stack_policy
from tb_core.scenario import schema as cfg
from tb_core.scenario.keys import set_path
from tb_core.scenario.schema import describe_errors, quoted

_TASK_ENTRY: TypeAdapter[Any] = TypeAdapter(cfg.TaskEntry)


def check_params(snap: Snapshot, values: dict[str, Any]) -> None:
    """Each new value against its field in the scenario schema (`tb_core.scenario.schema`, where the bounds are
    declared), so that a bad one is a 422 naming it before it reaches the loop."""
    if len(values) > MAX_PARAMS:
        raise HTTPException(422, f"body: at most {MAX_PARAMS} parameters at once, got {len(values)}")
    entries = {e["name"]: e for e in snap.stack}
    bad = []
    unknown = [key for key in values if key not in snap.params]
    if unknown:  # named once, the list of parameters once: the answer does not grow with the attack
        more = f" and {len(unknown) - MAX_NAMED} more" if len(unknown) > MAX_NAMED else ""
        named = ", ".join(quoted(k) for k in unknown[:MAX_NAMED])
        bad.append(f"unknown parameters {named}{more}; parameters are {sorted(snap.params)}")
    for key, value in values.items():
        if key not in snap.params:
            continue
        name, _, path = key.partition(".")
        field = cfg.ControllerConfig.model_fields.get(key)
        try:
            if field is not None:
                TypeAdapter(Annotated[field.annotation, field]).validate_python(value)
            elif name in entries:
                if isinstance(value, bool | str):
                    raise ValueError("must be a number")
                entry = copy.deepcopy(entries[name])
                set_path(entry, path, value)
                _TASK_ENTRY.validate_python(entry)
        except ValidationError as exc:
            bad.append(describe_errors(exc, at=key) if field is not None else describe_errors(exc, entry, at=name))
        except ValueError as exc:
            bad.append(f"{key}: {exc}, got {quoted(value)}")
    if bad:
        raise HTTPException(422, "; ".join(bad))


def placement_order(snap: Snapshot, placement: dict[str, str]) -> list[str]:
    """The stack's order after moving set-based tasks high or low (`tb_core.controller.policy.placement_order`)."""
    return stack_policy.placement_order(
        [e["name"] for e in snap.stack], {e["name"]: e["role"] for e in snap.stack}, placement
    )


def target_command(body: TargetIn, snap: Snapshot) -> dict[str, Any]:
    """The `set_target` arguments of a target, or a 422 naming what is out of bounds (also the stream's check)."""
    position = body.position[:2] if snap.root == "planar" else body.position
    if math.hypot(*position) > snap.target_range:
        raise HTTPException(
            422,
            f"position: {body.position} is out of reach (> {snap.target_range} m from the base "
            f"frame's origin in {snap.scenario})",
        )
    direction = body.direction
    if body.orientation is not None:
        norm = math.hypot(*body.orientation)  # hypot: no overflow of the squares
        if not 1e-9 < norm < math.inf:
            raise HTTPException(422, f"orientation: the quaternion's norm must be finite and non-zero, got {norm}")
        w, x, y, z = (c / norm for c in body.orientation)
        direction = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]  # R e_z
    if direction is not None and math.hypot(*direction) < 1e-9:
        raise HTTPException(422, "direction: must not be the zero vector")
    return {"position": list(body.position), "heading": body.heading, "direction": direction}


def in_scene(snap: Snapshot, position: list[float]) -> None:
    """A 422 unless an obstacle at `position` lies in the scene: within SCENE_SCALE times the reach of the origin."""
    bound = SCENE_SCALE * snap.target_range
    if math.hypot(*position) > bound:
        raise HTTPException(
            422, f"position: {position} is outside the scene (> {bound:g} m from the base frame's origin)"
        )


def known_obstacle(session: SessionLike, obstacle_id: str) -> None:
    ids = [str(o.get("id")) for o in session.snapshot.obstacles]
    if obstacle_id not in ids:
        raise HTTPException(404, f"id: unknown obstacle {obstacle_id!r}; obstacles are {ids}")
