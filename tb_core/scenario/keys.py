"""Dotted keys of a scenario's configuration (`stack.sigma_a.gain`, `setpoints.1.2`): every leaf listed, one set."""

from __future__ import annotations

from typing import Any


def _children(node: Any) -> list[tuple[str, Any]]:
    """A node's (key, child) pairs; items of a list of named tables go by name (stack.sigma_a), others by index."""
    if isinstance(node, dict):
        return [(str(k), v) for k, v in node.items()]
    if isinstance(node, list):
        named = all(isinstance(v, dict) and isinstance(v.get("name"), str) for v in node) and node
        return [(v["name"] if named else str(i), v) for i, v in enumerate(node)]
    return []


def flat_keys(config: Any, prefix: str = "") -> dict[str, Any]:
    """Every overridable leaf as dotted path -> value (list items by index: setpoints.1.2, or by name)."""
    children = _children(config)
    if not children and not isinstance(config, dict | list):
        return {prefix: config}
    out: dict[str, Any] = {}
    for key, value in children:
        out.update(flat_keys(value, f"{prefix}.{key}" if prefix else key))
    return out


def node_at(config: Any, path: str) -> Any:
    """The list or table at a dotted path (as `flat_keys` spells its leaves), or None."""
    node = config
    for part in path.split("."):
        node = dict(_children(node)).get(part)
        if node is None:
            return None
    return node if isinstance(node, dict | list) else None


def set_path(config: Any, path: str, value: Any) -> None:
    """Set the leaf at a dotted path (as `flat_keys` spells it) in place."""
    parts = path.split(".")
    node = config
    for part in parts[:-1]:
        node = dict(_children(node))[part]
    last = parts[-1]
    if isinstance(node, list):
        index = next(i for i, (key, _) in enumerate(_children(node)) if key == last)
        node[index] = value
    else:
        node[last] = value
