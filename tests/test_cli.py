"""The command line as a user runs it: `tb-demo list` and `tb-demo run` in a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from tb_core import scenarios
from tb_core.trace import read_csv


def _tb_demo(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120, check=False)  # fmt: skip


def test_list_names_every_scenario_with_a_description(tmp_path: Path) -> None:
    """`tb-demo list` prints one line per scenario file, name first, then its description."""
    out = _tb_demo("list", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines] == scenarios.scenario_names()
    assert all(len(line.split()) > 3 for line in lines)


def test_run_writes_a_full_precision_trace_and_a_figure(tmp_path: Path) -> None:
    """`tb-demo run` writes a CSV with a header whose numbers read back to the simulation's doubles, and a PNG;
    two runs are identical (deterministic)."""
    csv, png = tmp_path / "t.csv", tmp_path / "f.png"
    out = _tb_demo("run", "usm-case3", "--duration", "2", "--out", str(csv), "--plot", str(png), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    cols = read_csv(csv)
    sim = scenarios.load("usm-case3", ["duration=2"])
    trace = sim.run()
    assert list(cols) == list(trace.columns)
    for name in trace.columns:
        np.testing.assert_array_equal(cols[name], trace.column(name))
    again = tmp_path / "t2.csv"
    rerun = _tb_demo("run", "usm-case3", "--duration", "2", "--out", str(again), "--no-plot", cwd=tmp_path)
    assert rerun.returncode == 0, rerun.stderr
    assert again.read_text() == csv.read_text()


def test_run_rejects_an_unknown_key_and_a_bad_value(tmp_path: Path) -> None:
    """`--set` with an unknown key or a non-number exits with status 2 and a message naming it, writing nothing."""
    kx = "controllers.tpm-paper.stack.position.gains.kx"
    out = _tb_demo("run", "lwr-ellipse", "--set", f"{kx}=1", "--out", str(tmp_path / "x.csv"), cwd=tmp_path)
    assert out.returncode == 2 and "gains.kx" in out.stderr
    eps1 = "controllers.tpm-paper.stack.avoidance.eps1"
    out = _tb_demo("run", "lwr-ellipse", "--set", f"{eps1}=near", "--out", str(tmp_path / "x.csv"), cwd=tmp_path)
    assert out.returncode == 2 and "eps1" in out.stderr and "near" in out.stderr
    out = _tb_demo("run", "no-such-scenario", cwd=tmp_path)
    assert out.returncode == 2 and "no-such-scenario" in out.stderr
    assert not (tmp_path / "x.csv").exists()
