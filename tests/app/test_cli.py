"""The command line as a user runs it: `tb-demo list` and `tb-demo run` in a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from tb_core.scenario import files as scenarios
from tb_core.scenario.trace import read_csv


def _tb_demo(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120, check=False
    )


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


def test_run_with_hierarchy_adds_the_inspectors_columns_and_keeps_the_trace(tmp_path: Path) -> None:
    """`tb-demo run --hierarchy` writes the trace of a plain run, column for column, plus the inspector's columns per
    level (`h_<level>_rank`, ...; NaN while a set-based level is out of the hierarchy), whose ranks are within
    0..n joints and recorded for the levels always in it."""
    plain, inspected = tmp_path / "plain.csv", tmp_path / "inspected.csv"
    for path, extra in ((plain, ()), (inspected, ("--hierarchy",))):
        out = _tb_demo("run", "usm-case3", "--duration", "0.5", "--out", str(path), "--no-plot", *extra, cwd=tmp_path)
        assert out.returncode == 0, out.stderr
    base, cols = read_csv(plain), read_csv(inspected)
    for name in base:
        np.testing.assert_array_equal(cols[name], base[name])
    ranks = [name for name in cols if name.startswith("h_") and name.endswith("_rank")]
    assert ranks, list(cols)
    n_joints = sum(1 for name in base if name.startswith("q"))
    for name in ranks:
        finite = cols[name][np.isfinite(cols[name])]
        assert ((finite >= 0) & (finite <= n_joints)).all(), name
    assert any(np.isfinite(cols[name]).all() for name in ranks), "no level recorded at every step"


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


def _children(pid: int) -> set[int]:
    """The pids of pid's child processes (from /proc), recursively."""
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        for child in map(int, task.read_text().split()):
            found |= {child} | _children(child)
    return found


def test_serve_off_loopback_asks_a_token_and_sigterm_exits_within_2_s(tmp_path: Path) -> None:
    """`tb-demo serve --host 0.0.0.0` prints a URL with a generated token that the API requires; SIGTERM under
    load, with websockets open, exits 0 within 2 s and leaves no child process (loop, spare, session hosts) behind."""
    import os
    import re
    import signal
    import threading
    import time

    import httpx
    import websockets.sync.client

    from app.server import free_port

    port = free_port()
    log = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--host", "0.0.0.0", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
        cwd=tmp_path,
    )
    stop = threading.Event()
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]  # the URL line, printed once serving
        match = re.search(r"(http://\S+/)\?token=(\S+)", line)
        assert match, f"no URL with a token in {line!r}"
        base, token = match.groups()
        with httpx.Client(base_url=base.rstrip("/"), timeout=20.0) as client:
            deadline = time.monotonic() + 60.0
            while not _healthy(client):  # the URL may be printed a moment before the port accepts
                assert time.monotonic() < deadline, "the server never answered /api/health with 200"
                time.sleep(0.1)
            assert client.get("/api/state").status_code == 401
            assert client.get("/api/state", headers={"authorization": f"Bearer {token}"}).status_code == 200
        sockets = [
            websockets.sync.client.connect(
                base.replace("http://", "ws://"),
                subprotocols=["viser-v1.1.1"],
                additional_headers={"authorization": f"Bearer {token}"},
            )
            for _ in range(3)
        ]

        def load() -> None:
            with httpx.Client(
                base_url=base.rstrip("/"), timeout=5.0, headers={"authorization": f"Bearer {token}"}
            ) as c:
                while not stop.is_set():
                    try:
                        c.put("/api/target", json={"position": [0.3, 0.4, 0.3]})
                        c.get("/api/state")
                    except httpx.HTTPError:
                        return

        workers = [threading.Thread(target=load, daemon=True) for _ in range(4)]
        for w in workers:
            w.start()
        time.sleep(2.0)
        deadline = time.monotonic() + 30.0
        while len(children := _children(proc.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)  # the spare loop starts after the first one, later on a busy machine
        assert len(children) >= 2, children  # the loop and its spare
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=15)
        elapsed = time.monotonic() - t0
        assert code == 0
        assert elapsed < 2.0, f"SIGTERM took {elapsed:.2f} s"
        time.sleep(0.2)
        left = [
            pid
            for pid in children
            if Path(f"/proc/{pid}").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
        ]
        assert not left, f"children left behind: {left}"
        for ws in sockets:
            ws.close()
    finally:
        stop.set()
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


def _healthy(client: Any) -> bool:
    import httpx

    try:
        return client.get("/api/health").status_code == 200
    except httpx.TransportError:
        return False


def test_compare_writes_both_traces_and_a_figure_and_wants_a_b(tmp_path: Path) -> None:
    """`tb-demo compare NAME --b KEY=VALUE` writes a.csv (the scenario's own run, to the bit), b.csv and
    compare.png and says how far apart they ended; without --b it exits 2 saying what --b is for."""
    gain = "controllers.set-based.stack.ee.gains.k=3.0"
    out = _tb_demo("compare", "usm-case2", "--b", gain, "--duration", "0.3", "--out", "c", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "EE apart at most" in out.stderr
    assert (tmp_path / "c" / "compare.png").read_bytes()[:4] == b"\x89PNG"
    a, plain = read_csv(tmp_path / "c" / "a.csv"), scenarios.load("usm-case2", ["duration=0.3"]).run()
    for name in plain.columns:
        np.testing.assert_array_equal(a[name], plain.column(name))
    assert read_csv(tmp_path / "c" / "b.csv")["q1"][-1] != a["q1"][-1]
    missing = _tb_demo("compare", "usm-case2", cwd=tmp_path)
    assert missing.returncode == 2 and "--b" in missing.stderr
