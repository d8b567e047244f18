"""Where the project's data files are: the repository's `assets/` (scenario files, the papers' URDFs).

`assets/` stays at the top of the repository. A wheel carries it inside the package, as `tb_core/assets` (setup.py
maps it there); a checkout, and an editable install of one, has it beside `tb_core/`. Whatever reads an asset asks
`assets_dir()`, so that both layouts read the same names.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def asset_dirs() -> list[Path]:
    """The folders that may hold the assets, in the order they are tried: the installed package's, the checkout's."""
    package = files("tb_core")
    # pinocchio and glob open assets by path, so the package's copy counts only when the package is a folder on disk
    # (as pip installs it: wheels are unpacked); a zip member is not one
    shipped = [package / "assets"] if isinstance(package, Path) else []
    return [*shipped, Path(__file__).resolve().parents[2] / "assets"]


def assets_dir() -> Path:
    """The first of `asset_dirs()` that exists, else the first of them (what reads it then fails naming a real place:
    `tb_core.scenario.files` says where it looked)."""
    candidates = asset_dirs()
    return next((d for d in candidates if d.is_dir()), candidates[0])
