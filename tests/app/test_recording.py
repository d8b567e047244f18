"""`tb-demo record`: a headless run written as a replay that plays without a server (app/recording.py), read back
from the file it writes: viser's embedded recording decoded here as its client decodes it."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support.replays import embedded_recording

from app.recording import MAX_SECONDS, RecordingError, record
from app.ui.deadband import POSITION_M
from tb_core.scenario import files as scenarios
from tb_core.scenario.trace import read_csv


def test_a_recording_holds_the_run_it_replays(tmp_path: Path) -> None:
    """The folder has the replay, its page, the trace and the figure; the trace equals a plain headless run of the
    same scenario to the bit; the replay lasts the simulated duration, its messages come in time order, and the EE
    axes it shows last are where the run's EE ended (within the page's deadband) and moved on the way."""
    made = record("lwr-ellipse", tmp_path / "replay", duration=1.0, fps=10)
    folder = made.folder
    assert sorted(p.name for p in folder.iterdir()) == ["figure.png", "index.html", "scene.html", "trace.csv"]
    assert (folder / "figure.png").read_bytes()[:4] == b"\x89PNG"
    page = (folder / "index.html").read_text()
    assert 'src="scene.html"' in page and 'src="figure.png"' in page and 'href="trace.csv"' in page

    sim = scenarios.load("lwr-ellipse", ["duration=1.0"])
    trace = sim.run()
    recorded = read_csv(folder / "trace.csv")
    for name in trace.columns:
        np.testing.assert_array_equal(recorded[name], trace.column(name))

    replay = embedded_recording((folder / "scene.html").read_text())
    assert replay["durationSeconds"] == pytest.approx(sim.n_steps * sim.dt, abs=1e-9)
    times = [t for t, _ in replay["messages"]]
    assert times == sorted(times) and times[-1] <= replay["durationSeconds"] + 1e-9
    ee = [(t, m["position"]) for t, m in replay["messages"] if m["type"] == "SetPositionMessage" and m["name"] == "/ee"]
    assert len(ee) > 5, "the EE axes should move through the replay"
    assert np.linalg.norm(np.asarray(ee[-1][1]) - sim.status().ee_position) <= POSITION_M + 1e-9
    assert made.frames == math.ceil(sim.n_steps / 100) and made.replay_bytes == (folder / "scene.html").stat().st_size


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"fps": 0}, "fps"),
        ({"fps": 61}, "fps"),
        ({"fps": 2.5}, "fps"),
        ({"duration": 0.0}, "duration"),
        ({"duration": -1.0}, "duration"),
        ({"duration": math.nan}, "duration"),
        ({"duration": MAX_SECONDS + 1}, "duration"),
    ],
)
def test_a_recording_out_of_its_bounds_is_refused_before_any_run(
    tmp_path: Path, kwargs: dict[str, Any], named: str
) -> None:
    """fps outside 1..60 (or not whole) and a duration outside (0, MAX_SECONDS] are refused with the bound named,
    and nothing is written."""
    with pytest.raises(RecordingError, match=named):
        record("usm-case2", tmp_path / "replay", **kwargs)
    assert not (tmp_path / "replay").exists()


def test_a_folder_that_is_not_empty_is_kept_unless_overwrite_is_asked(tmp_path: Path) -> None:
    """A folder with a file in it is refused and left as it was; with overwrite the replay replaces it; a bad
    override is refused by the scenario's schema with its key named, and the folder is untouched."""
    folder = tmp_path / "replay"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(RecordingError, match="not an empty folder"):
        record("usm-case2", folder, duration=0.2)
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]
    with pytest.raises(ValueError, match="no_such_key"):
        record("usm-case2", folder, duration=0.2, overrides=["no_such_key=1"], overwrite=True)
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]
    record("usm-case2", folder, duration=0.2, overwrite=True)
    assert sorted(p.name for p in folder.iterdir()) == ["figure.png", "index.html", "scene.html", "trace.csv"]


@pytest.mark.slow
def test_the_command_records_and_names_what_it_refuses(tmp_path: Path) -> None:
    """`tb-demo record` writes the folder and exits 0; again into the same folder it exits 2 naming --overwrite;
    an unknown scenario exits 2 naming it."""

    def tb_demo(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "app.cli", "record", *args],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=120,
            check=False,
        )

    made = tb_demo("usm-case2", "--duration", "0.3", "--fps", "10", "--out", "r")
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "r" / "scene.html").is_file()
    again = tb_demo("usm-case2", "--duration", "0.3", "--out", "r")
    assert again.returncode == 2 and "--overwrite" in again.stderr
    unknown = tb_demo("no-such-scenario", "--out", "s")
    assert unknown.returncode == 2 and "no-such-scenario" in unknown.stderr
    assert not (tmp_path / "s").exists()
