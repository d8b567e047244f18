"""The API's own checks of a request against the session's state before it reaches the loop: parameters against
their schema fields, an obstacle's id; and the command layer's ValueErrors (app/commands.py) as HTTP errors."""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import HTTPException
from pydantic import TypeAdapter, ValidationError

from app.api.models import MAX_NAMED, MAX_PARAMS
from app.session_like import SessionLike
from app.state_block import Snapshot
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


def known_obstacle(session: SessionLike, obstacle_id: str) -> None:
    ids = [str(o.get("id")) for o in session.snapshot.obstacles]
    if obstacle_id not in ids:
        raise HTTPException(404, f"id: unknown obstacle {obstacle_id!r}; obstacles are {ids}")


@contextlib.contextmanager
def refused(status: int = 422) -> Iterator[None]:
    """A ValueError of the command layer (app/commands.py) inside as an HTTP error of `status`, with its message."""
    try:
        yield
    except ValueError as exc:
        raise HTTPException(status, str(exc)) from None
