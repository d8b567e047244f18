"""Scenario files (`assets/scenarios/*.json`): listing, loading, `key=value` overrides, and building a simulation."""

from __future__ import annotations

import copy
import difflib
import functools
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from tb_core.scenario.assets import asset_dirs, assets_dir
from tb_core.scenario.keys import flat_keys, node_at, set_path
from tb_core.scenario.schema import ScenarioConfig, parse

if TYPE_CHECKING:
    from collections.abc import Callable

    from tb_core.controller.setup import StackSetup, Stepper
    from tb_core.scenario.simulation import Simulation

SCENARIOS = assets_dir() / "scenarios"
# more folders of scenario files (os.pathsep-separated): `tb-demo serve --urdf` and `--scenario FILE` put theirs here,
# where the loop's child process (spawned, with this environment) finds them too
EXTRA_DIRS_ENV = "TB_DEMO_SCENARIO_DIRS"


def _folders() -> list[Path]:
    extra = [Path(d) for d in os.environ.get(EXTRA_DIRS_ENV, "").split(os.pathsep) if d]
    return [SCENARIOS, *extra]


def _files() -> dict[str, Path]:
    if not any(SCENARIOS.glob("*.json")):
        # an install without its assets would list nothing (or only an added folder's files) and call every scenario
        # unknown; `tb-demo run` and `tb-demo serve` report a LookupError as one line
        tried = ", ".join(map(str, asset_dirs()))
        raise LookupError(
            f"no scenario files: {SCENARIOS} holds no *.json; tb-demo reads its assets from the first of these folders "
            f"that exists: {tried} (is assets/ installed?)"
        )
    files: dict[str, Path] = {}
    for folder in reversed(_folders()):  # the project's own files win over a folder's of the same name
        files.update({p.stem: p for p in folder.glob("*.json")})
    return files


def scenario_names() -> list[str]:
    return sorted(_files())


def add_folder(folder: Path) -> None:
    """Scenario files in `folder` are listed and loaded from now on (and in processes this one starts)."""
    dirs = [d for d in os.environ.get(EXTRA_DIRS_ENV, "").split(os.pathsep) if d]
    if str(folder) not in dirs:
        os.environ[EXTRA_DIRS_ENV] = os.pathsep.join([*dirs, str(folder)])


def file_config(name: str) -> dict[str, Any]:
    """A scenario file's contents as written (an `arm-teleop` file is not expanded)."""
    path = _files().get(name)
    if path is None:
        close = difflib.get_close_matches(name, scenario_names(), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; scenarios are {', '.join(scenario_names())}"
        raise KeyError(f"unknown scenario {name!r}{hint}")
    return resolve_paths(json.loads(path.read_text()), path.parent)


def resolve_paths(config: dict[str, Any], base: Path) -> dict[str, Any]:
    """A URDF robot's file paths made absolute from `base` (the scenario file's folder), in place."""
    robot = config.get("robot")
    if isinstance(robot, dict):
        for key in ("urdf", "srdf"):
            if isinstance(robot.get(key), str):
                robot[key] = str((base / Path(robot[key]).expanduser()).resolve())
        dirs = robot.get("package_dir")
        if isinstance(dirs, str | list):
            robot["package_dir"] = [
                str((base / Path(d).expanduser()).resolve()) for d in ([dirs] if isinstance(dirs, str) else dirs)
            ]
    return config


def expand(config: dict[str, Any]) -> dict[str, Any]:
    """The whole scenario of a file's contents: an `arm-teleop` file is written out from its robot's model."""
    if config.get("kind") != "arm-teleop":
        return config
    return copy.deepcopy(_expanded(json.dumps(config, sort_keys=True)))


@functools.lru_cache(maxsize=32)
def _expanded(text: str) -> dict[str, Any]:
    # deriving the posture, reach and obstacles samples the model: once per file contents and process
    from tb_core.scenario.arm_teleop import expand as expand_arm

    return expand_arm(json.loads(text))


def load_config(name: str) -> dict[str, Any]:
    """The whole scenario of a file, every key that `--set` and the live edits can change."""
    return expand(file_config(name))


def headless_duration(config: dict[str, Any]) -> float:
    """Seconds a headless run of `config` lasts unless told: a live scenario runs for a day on the server, and its
    `run_duration` headless; any other its `duration`."""
    return float(config["run_duration"] if config.get("run_duration") is not None else config["duration"])


def is_interactive(name: str) -> bool:
    """Whether a viewer may change anything in the scenario (its file's `controls`; every arm-teleop file)."""
    config = file_config(name)
    return config.get("kind") == "arm-teleop" or any(config.get("controls", {}).values())


def describe() -> list[tuple[str, str]]:
    """(name, one-line description) of every scenario."""
    return [(n, _description(file_config(n))) for n in scenario_names()]


def _description(config: dict[str, Any]) -> str:
    if "description" in config:
        return config["description"]
    robot = config["robot"]
    return f"{robot if isinstance(robot, str) else Path(robot['urdf']).name}: arm teleoperation, both controllers"


def apply_overrides(config: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """A copy of config with each 'key=value' applied in order; unknown keys and bad values raise ValueError naming
    them. A key is a leaf (`controllers.tpm-paper.stack.avoidance.eps2`), a whole list or table, replaced by a JSON
    value (`obstacles=[{"position": [0.4, 0, 0.5], "radius": 0.03}]`, `obstacles=[]`), or a top-level scenario key
    the file leaves at its default (`ruler=true`). A value written `[...]` or `{...}` is JSON; the keys a
    replacement brings are keys for the overrides after it (`obstacles.0.motion.speed`)."""
    config = copy.deepcopy(config)
    for item in overrides:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep:
            raise ValueError(f"override {item!r} must be key=value")
        if key in ("name",):
            raise ValueError(f"override key {key!r} cannot be changed")
        head = key.split(".")[0]
        if head not in config and head in _DEFAULTED:
            config[head] = copy.deepcopy(_DEFAULTED[head])
        leaves = flat_keys(config)
        if text[:1] in ("[", "{") and (key in leaves or node_at(config, key) is not None):
            set_path(config, key, _json(text, key))
        elif key in leaves:
            set_path(config, key, _parse_like(leaves[key], text, key))
        else:
            close = difflib.get_close_matches(key, list(leaves), n=3)
            raise ValueError(f"unknown key {key!r}" + (f"; did you mean {', '.join(close)}?" if close else ""))
    return config


def _as_data(value: Any) -> Any:
    return value.model_dump() if isinstance(value, BaseModel) else value


# the top-level scenario keys a file may leave out, at their defaults (as JSON data: a key under one can be set)
_DEFAULTED: dict[str, Any] = {
    name: _as_data(field.get_default(call_default_factory=True))
    for name, field in ScenarioConfig.model_fields.items()
    if not field.is_required()
}


def _json(text: str, key: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{key}: not JSON: {exc.msg} at character {exc.pos} of {text!r}") from None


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


def build(config: dict[str, Any], make_stepper: Callable[[StackSetup], Stepper] | None = None) -> Simulation:
    """The simulation of a scenario file's contents (stepped by `make_stepper`'s steppers, the compiled step by
    default); a ValueError names each bad JSON path and value."""
    from tb_core.scenario.simulation import Simulation

    parsed = parse(ScenarioConfig, config, f"scenario {config.get('name')!r}")
    return Simulation(parsed) if make_stepper is None else Simulation(parsed, make_stepper)


def load(name: str, overrides: list[str] | None = None) -> Simulation:
    """Build the named scenario with its overrides applied."""
    return build(apply_overrides(load_config(name), overrides or []))
