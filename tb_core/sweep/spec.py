"""The typed schema of sweep specs (`assets/sweeps/*.json`): what a parameter study runs and what it keeps.

A spec names one or more scenarios, overrides applied to every run (`set`), the overrides to vary (`vary`: a grid, a
zip of lists, seeded random samples and explicit cases, combined as a product), the simulated duration, and the
figures of merit to keep (named functions of `tb_core.sweep.merits`, plus any trace column's min/max/mean/final).
Every key is a key that `tb-demo run --set` accepts; a key the scenario refuses is a row with its error, not a spec
error (a spec may sweep several scenarios that do not all have it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, StrictBool, StrictFloat, StrictInt, StrictStr, model_validator

from tb_core.scenario.assets import assets_dir
from tb_core.scenario.schema import Strict, parse

# a --set value: JSON true/false, an integer, a float, a string (a controller's name), or a list or table that
# replaces the scenario's whole (`obstacles`, a motion's `direction`)
Value = StrictBool | StrictInt | StrictFloat | StrictStr | list[Any] | dict[str, Any]
# a varied key that is no override: `scenario` restricts its case to that scenario (per-scenario values, such as the
# frames of an arm's elbow); `tag.NAME` is a column of the table only (a readable name for a case's values)
SCENARIO_KEY, TAG_PREFIX = "scenario", "tag."
Key = Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")]
Statistic = Literal["min", "max", "mean", "final"]
SWEEPS = "sweeps"  # the folder of assets/ that holds the project's sweep specs


class RandomRange(Strict):
    """One key drawn uniformly in [low, high) (log: uniformly in log space, low > 0; integer: rounded down)."""

    low: float
    high: float
    log: bool = False
    integer: bool = False

    @model_validator(mode="after")
    def _ordered(self) -> RandomRange:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"a random range needs finite low < high, got [{self.low}, {self.high}]")
        if self.log and self.low <= 0.0:
            raise ValueError(f"a log range needs low > 0, got {self.low}")
        return self


class RandomSamples(Strict):
    """`samples` cases, each key drawn from its range by numpy's default_rng(seed), keys in the order written."""

    seed: Annotated[int, Field(ge=0)]
    samples: Annotated[int, Field(ge=1, le=100_000)]
    keys: dict[Key, RandomRange] = Field(min_length=1)


class Vary(Strict):
    """The overrides to vary. Each block present gives a list of partial cases; the cases are their product."""

    # every combination of the lists
    grid: dict[Key, Annotated[list[Value], Field(min_length=1)]] = Field(default_factory=dict)
    # the lists advanced together
    zip: dict[Key, Annotated[list[Value], Field(min_length=1)]] = Field(default_factory=dict)
    random: RandomSamples | None = None
    cases: list[dict[Key, Value]] = Field(default_factory=list)  # explicit cases, each its own set of keys

    @model_validator(mode="after")
    def _consistent(self) -> Vary:
        lengths = {len(v) for v in self.zip.values()}
        if len(lengths) > 1:
            raise ValueError(f"the zip lists must have one length, got {sorted(lengths)}")
        blocks = [set(self.grid), set(self.zip), set(self.random.keys) if self.random else set()]
        blocks.append({k for case in self.cases for k in case})
        seen: set[str] = set()
        for keys in blocks:
            twice = sorted(seen & keys)
            if twice:
                raise ValueError(f"key {twice[0]!r} is varied by two blocks")
            seen |= keys
        return self

    def varied_keys(self) -> list[str]:
        """Every varied key but `scenario`, in the order written (grid, zip, random, cases)."""
        keys = [*self.grid, *self.zip, *(self.random.keys if self.random else {})]
        keys += [k for case in self.cases for k in case if k not in keys]
        return [k for k in dict.fromkeys(keys) if k != SCENARIO_KEY]

    def scenarios_named(self) -> set[str]:
        """The scenarios the `scenario` key's values name."""
        values = [*self.grid.get(SCENARIO_KEY, []), *self.zip.get(SCENARIO_KEY, [])]
        values += [case[SCENARIO_KEY] for case in self.cases if SCENARIO_KEY in case]
        return {str(v) for v in values}


class SweepSpec(Strict):
    name: Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_\-]+$")]
    description: str = ""
    scenarios: list[Annotated[str, Field(min_length=1)]] = Field(min_length=1)
    # seconds simulated per run; None: the scenario's run_duration (a live scenario's), else its duration
    duration: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] | None = None
    set: dict[Key, Value] = Field(default_factory=dict)  # overrides of every run
    vary: Vary = Field(default_factory=Vary)
    # named figures of merit (`tb_core.sweep.merits.MERITS`); a merit a scenario's trace cannot give is NaN
    merits: list[str] = Field(default_factory=list)
    # trace column -> statistics: the row's "COLUMN.STAT" (NaN samples skipped)
    columns: dict[str, Annotated[list[Statistic], Field(min_length=1)]] = Field(default_factory=dict)
    # the EE error (m, or the trace's units) under which a run counts as settled
    settle_tolerance: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 0.01

    @model_validator(mode="after")
    def _known(self) -> SweepSpec:
        from tb_core.sweep.merits import MERITS

        unknown = [m for m in self.merits if m not in MERITS]
        if unknown:
            raise ValueError(f"unknown figure of merit {unknown[0]!r}; they are {sorted(MERITS)}")
        twice = sorted(set(self.set) & set(self.vary.varied_keys()))
        if twice:
            raise ValueError(f"key {twice[0]!r} is both set and varied")
        if self.duration is not None and ("duration" in self.set or "duration" in self.vary.varied_keys()):
            raise ValueError("duration is given twice: as the spec's duration and as an override")
        stray = sorted(self.vary.scenarios_named() - set(self.scenarios))
        if stray:
            raise ValueError(f"vary names scenario {stray[0]!r}, which is not one of the spec's {self.scenarios}")
        if SCENARIO_KEY in self.set or (self.vary.random and SCENARIO_KEY in self.vary.random.keys):
            raise ValueError("scenario is varied by the spec's scenarios, or restricted in grid, zip or cases")
        return self


def spec_path(name_or_path: str | Path) -> Path:
    """A spec file: a path as given if it exists, else assets/sweeps/NAME.json (a name without .json)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = assets_dir() / SWEEPS / f"{path.stem if path.suffix == '.json' else path.name}.json"
    if shipped.is_file():
        return shipped
    names = ", ".join(sorted(p.stem for p in (assets_dir() / SWEEPS).glob("*.json")))
    raise LookupError(f"no sweep spec {str(name_or_path)!r}: not a file, nor one of assets/sweeps ({names})")


def load_spec(name_or_path: str | Path) -> SweepSpec:
    """The spec of a file or a shipped name; a ValueError names each bad path and value."""
    path = spec_path(name_or_path)
    try:
        data: Any = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"sweep spec {path}: not JSON: {exc}") from None
    return parse(SweepSpec, data, f"sweep spec {path}")
