"""Where the library finds its assets: beside the sources in a checkout, inside the package when installed from a wheel.

The wheel itself (built, installed into a fresh venv, listing every scenario and running one) is checked by .ci/run.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import tb_core
from tb_core.scenario import assets
from tb_core.scenario import files as scenarios

ROOT = Path(tb_core.__file__).resolve().parents[1]


def test_a_checkout_reads_the_assets_beside_its_sources(monkeypatch: pytest.MonkeyPatch) -> None:
    """In the repository (no `tb_core/assets` in it), the assets are the top-level assets/ and every scenario file in
    it is listed, under its file name."""
    monkeypatch.delenv(scenarios.EXTRA_DIRS_ENV, raising=False)
    assert assets.assets_dir() == ROOT / "assets"
    assert scenarios.scenario_names() == sorted(p.stem for p in (ROOT / "assets" / "scenarios").glob("*.json"))


def test_an_installed_package_reads_its_own_copy(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A package folder that carries `assets/` (as the wheel's `tb_core/` does) is read before the checkout's, and one
    that does not falls back to the checkout's."""
    package = tmp_path / "site-packages" / "tb_core"
    monkeypatch.setattr(assets, "files", lambda _name: package)
    assert assets.assets_dir() == ROOT / "assets"
    (package / "assets").mkdir(parents=True)
    assert assets.assets_dir() == package / "assets"
    assert assets.asset_dirs() == [package / "assets", ROOT / "assets"]


def test_an_empty_catalogue_is_an_error_naming_where_it_looked(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Without the project's scenario files, listing scenarios raises a LookupError that names the folder it read and
    every place the assets are looked for, even when an added folder holds a scenario of its own."""
    empty, added = tmp_path / "scenarios", tmp_path / "added"
    empty.mkdir()
    added.mkdir()
    (added / "mine.json").write_text("{}")
    monkeypatch.setattr(scenarios, "SCENARIOS", empty)
    monkeypatch.setenv(scenarios.EXTRA_DIRS_ENV, str(added))
    with pytest.raises(LookupError) as error:
        scenarios.scenario_names()
    message = str(error.value)
    assert str(empty) in message
    for place in assets.asset_dirs():
        assert str(place) in message


def test_only_the_locator_names_the_assets_folder() -> None:
    """No module of tb_core/ or app/ but `tb_core.scenario.assets` spells out the assets folder, so that a checkout
    and an installed wheel read the same files."""
    spelled = []
    for path in sorted([*(ROOT / "tb_core").rglob("*.py"), *(ROOT / "app").rglob("*.py")]):
        if path == ROOT / "tb_core" / "scenario" / "assets.py":
            continue
        strings = [
            n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant) and isinstance(n.value, str)
        ]
        spelled += [f"{path.relative_to(ROOT)}:{n.lineno}" for n in strings if n.value.split("/")[0] == "assets"]
    assert spelled == []
