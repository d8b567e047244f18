"""Scenario files (`assets/scenarios/*.json`): listing, loading, `key=value` overrides, and building a simulation."""

from __future__ import annotations

import copy
import difflib
import json
from typing import Any

from tb_core.robots import ASSETS
from tb_core.simulation import Simulation

SCENARIOS = ASSETS / "scenarios"


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIOS.glob("*.json"))


def load_config(name: str) -> dict[str, Any]:
    path = SCENARIOS / f"{name}.json"
    if not path.is_file():
        close = difflib.get_close_matches(name, scenario_names(), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; scenarios are {', '.join(scenario_names())}"
        raise KeyError(f"unknown scenario {name!r}{hint}")
    return json.loads(path.read_text())


def describe() -> list[tuple[str, str]]:
    """(name, one-line description) of every scenario."""
    return [(n, load_config(n)["description"]) for n in scenario_names()]


def flat_keys(config: Any, prefix: str = "") -> dict[str, Any]:
    """Every overridable leaf as dotted path -> value (list items by index: setpoints.1.2)."""
    out: dict[str, Any] = {}
    items = config.items() if isinstance(config, dict) else enumerate(config) if isinstance(config, list) else None
    if items is None:
        return {prefix: config}
    for key, value in items:
        out.update(flat_keys(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def apply_overrides(config: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """A copy of config with each 'key=value' applied; unknown keys and bad values raise ValueError naming them."""
    config = copy.deepcopy(config)
    leaves = flat_keys(config)
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"override {item!r} must be key=value")
        if key in ("name", "kind"):
            raise ValueError(f"override key {key!r} cannot be changed")
        if key not in leaves:
            close = difflib.get_close_matches(key, list(leaves), n=3)
            raise ValueError(f"unknown key {key!r}" + (f"; did you mean {', '.join(close)}?" if close else ""))
        old = leaves[key]
        value = _parse_like(old, text.strip(), key)
        target: Any = config
        parts = key.split(".")
        for part in parts[:-1]:
            target = target[int(part)] if isinstance(target, list) else target[part]
        last = parts[-1]
        if isinstance(target, list):
            target[int(last)] = value
        else:
            target[last] = value
    return config


def _parse_like(old: Any, text: str, key: str) -> Any:
    if isinstance(old, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"{key} must be true or false, got {text!r}")
        return text.lower() in ("true", "1")
    if isinstance(old, int | float):
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{key} must be a number, got {text!r}") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"{key} must be finite, got {text!r}")
        return int(value) if isinstance(old, int) and value.is_integer() else value
    return text


def build(config: dict[str, Any]) -> Simulation:
    kind = config.get("kind")
    if kind == "usm":
        from tb_core.usm_simulation import USMSimulation

        return USMSimulation(config)
    if kind == "lwr-tpm":
        from tb_core.lwr_simulation import LWRSimulation

        return LWRSimulation(config)
    if kind == "lwr-teleop":
        from tb_core.lwr_teleop import LWRTeleopSimulation

        return LWRTeleopSimulation(config)
    raise ValueError(f"scenario {config.get('name')!r}: unknown kind {kind!r}")


def load(name: str, overrides: list[str] | None = None) -> Simulation:
    """Build the named scenario with its overrides applied."""
    return build(apply_overrides(load_config(name), overrides or []))

