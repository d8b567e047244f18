"""A spec's cases: every scenario times the product of its vary blocks, each case a scenario and its overrides."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tb_core.sweep.spec import SCENARIO_KEY, TAG_PREFIX, SweepSpec, Vary


@dataclass(frozen=True)
class Case:
    """One run of a sweep: a scenario, the varied values (`values`) and the overrides of every run (`fixed`)."""

    index: int
    scenario: str
    values: dict[str, Any]
    fixed: dict[str, Any]
    duration: float | None

    @property
    def case_id(self) -> str:
        """What identifies the run whatever the spec's order: its scenario, overrides and duration, and its tags if
        it has any (a resumed sweep reuses a row only when all match)."""
        tags = {k: v for k, v in self.values.items() if k.startswith(TAG_PREFIX)}
        text = json.dumps([self.scenario, self.overrides(), self.duration, *([tags] if tags else [])], sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def overrides(self) -> list[str]:
        """The `--set KEY=VALUE` texts of the case, fixed ones first; floats at repr precision (read back exactly),
        lists and tables as JSON; tags are not overrides."""
        values = {**self.fixed, **self.values}
        return [f"{key}={override_text(value)}" for key, value in values.items() if not key.startswith(TAG_PREFIX)]


def override_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | dict):
        return json.dumps(value)
    return str(value)


def expand(spec: SweepSpec) -> list[Case]:
    """The cases, scenario by scenario, then in the product order of grid, zip, random and explicit cases."""
    blocks = [_grid(spec.vary), _zipped(spec.vary), _random(spec.vary), spec.vary.cases or [{}]]
    cases = []
    for scenario in spec.scenarios:
        for parts in itertools.product(*blocks):
            values: dict[str, Any] = {}
            for part in parts:
                values.update(part)
            if values.pop(SCENARIO_KEY, scenario) != scenario:
                continue  # a part meant for another scenario
            cases.append(Case(len(cases), scenario, values, dict(spec.set), spec.duration))
    return cases


def _grid(vary: Vary) -> list[dict[str, Any]]:
    keys = list(vary.grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*vary.grid.values())]


def _zipped(vary: Vary) -> list[dict[str, Any]]:
    if not vary.zip:
        return [{}]
    keys = list(vary.zip)
    return [dict(zip(keys, values, strict=True)) for values in zip(*vary.zip.values(), strict=True)]


def _random(vary: Vary) -> list[dict[str, Any]]:
    """The samples of one generator, key by key in the order written: the same seed draws the same cases."""
    random = vary.random
    if random is None:
        return [{}]
    rng = np.random.default_rng(random.seed)
    columns: dict[str, list[Any]] = {}
    for key, r in random.keys.items():
        if r.log:
            draws = np.exp(rng.uniform(math.log(r.low), math.log(r.high), random.samples))
        else:
            draws = rng.uniform(r.low, r.high, random.samples)
        columns[key] = [math.floor(x) for x in draws] if r.integer else [float(x) for x in draws]
    return [{key: columns[key][i] for key in columns} for i in range(random.samples)]
