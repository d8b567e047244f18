"""The wheel's package layout; the metadata is in pyproject.toml.

assets/ stays at the top of the repository and ships inside the wheel as `tb_core/assets`, where
`tb_core.scenario.assets.assets_dir` finds it. pyproject.toml alone cannot say "every package found, plus this mapped
folder": setuptools' `packages` there is either a search or a list, never both; a search finds folders only where
they lie (there is no `tb_core/assets` in the tree), and a list would have to be kept up by hand with each new package.
"""

from setuptools import find_namespace_packages, find_packages, setup

# each folder of assets/ is a package too, with all its files as data: setuptools warns of (and will drop) a data
# folder that Python could import but that is missing from `packages`
ASSETS = ["tb_core.assets", *(f"tb_core.assets.{name}" for name in find_namespace_packages(where="assets"))]

setup(
    packages=[*find_packages(include=["tb_core*", "app*"]), *ASSETS],
    package_dir={"tb_core.assets": "assets"},
    package_data={name: ["*"] for name in ASSETS},
)
