"""The README's screenshot, taken the way a user sees the page: a real `tb-demo serve`, a real headless Chromium.

The scene is set through the API first: on an arm scenario the obstacle nearest to the arm is moved to sit between
the avoidance task's two distances (eps1 < d < eps2) from the critical link (on a URDF arm whose own links are
nearest to each other, nearer than they are), so that the picture shows the relaxed avoidance at work next to the
pointing cone and the live plots; a URDF arm's picture waits for its visual meshes. The software-WebGL notice
that headless Chromium raises is dismissed as a user would dismiss it, and the picture is taken only once the loop
runs at its rate.

    .venv/bin/python scripts/screenshot.py [--scenario lwr-teleop] [--out docs/screenshot.png]
    .venv/bin/python scripts/screenshot.py --scenario panda-teleop --out docs/panda.png

Needs the test extra (playwright) and Debian's chromium at /usr/bin/chromium (`scripts/bootstrap --test`).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from app.server import free_port
from tb_core.collision.link_shapes import collision_shapes
from tb_core.collision.obstacles import Obstacles
from tb_core.collision.shape_proximity import ShapeProximity
from tb_core.robot.urdf import load_arm
from tb_core.scenario import files as scenarios

log = logging.getLogger("screenshot")

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
RATE_SHARE = 0.95  # the loop must run at this share of its target rate when the picture is taken


def wait(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.2)
    return value


@contextlib.contextmanager
def served(scenario: str) -> Iterator[httpx.Client]:
    """`tb-demo serve` on a free loopback port, stopped on exit."""
    port = free_port()
    command = [str(Path(sys.executable).with_name("tb-demo")), "serve", "--port", str(port), "--scenario", scenario]
    server = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=20.0) as api:

            def healthy() -> bool:
                if server.poll() is not None:
                    raise RuntimeError(f"tb-demo serve exited: {server.stderr.read() if server.stderr else ''}")
                with contextlib.suppress(httpx.HTTPError):
                    return api.get("/api/health").json()["status"] == "ok"
                return False

            wait(healthy, 60.0, "the server")
            yield api
    finally:
        server.terminate()
        server.wait(timeout=10)


def stage_avoidance(api: httpx.Client) -> None:
    """Move the obstacle nearest to the arm to the middle of the avoidance band of the critical link."""
    state = api.get("/api/state").json()
    witness, nearest = state.get("witness"), state.get("witness_obstacle")
    avoidance = next((t for t in api.get("/api/tasks").json() if t.get("kind") == "avoidance"), None)
    if witness is None or nearest is None or avoidance is None or not state["obstacles"]:
        log.info("no avoidance task or obstacle in %s: the scene is left as it is", state["scenario"])
        return
    eps1, eps2 = avoidance["eps1"], avoidance["eps2"]
    centres = np.array([o["position"] for o in state["obstacles"]])
    radii = np.array([o["radius"] for o in state["obstacles"]])
    on_obstacle = np.abs(np.linalg.norm(centres - nearest, axis=1) - radii).min() < 1e-3
    config = scenarios.load_config(state["scenario"])
    if not on_obstacle and config["kind"] == "arm-teleop":  # two links are nearest: an obstacle must come nearer
        stage_arm(api, config, state, eps1, 0.5 * (eps1 + min(eps2, state["d_minimal"])))
        return
    obstacle = state["obstacles"][int(np.argmin(np.linalg.norm(centres - nearest, axis=1)))]
    away = np.asarray(obstacle["position"]) - np.asarray(witness)
    away /= np.linalg.norm(away)
    position = np.asarray(witness) + away * (obstacle["radius"] + 0.5 * (eps1 + eps2))
    api.put(f"/api/obstacles/{obstacle['id']}", json={"position": position.tolist()}).raise_for_status()
    log.info(
        "obstacle %s moved to %s, %.3f m from the critical link",
        obstacle["id"],
        position.round(3).tolist(),
        0.5 * (eps1 + eps2),
    )


def stage_arm(api: httpx.Client, config: dict[str, Any], state: dict[str, Any], eps1: float, gap: float) -> None:
    """A URDF arm whose nearest pair is two of its links: move the obstacle nearest to the EE to `gap` from the
    links' collision shapes (python-fcl at the arm's configuration), nearer than the two links are to each other,
    so that it is the one the avoidance task pushes away from."""
    arm = load_arm(config["robot"])
    robot = arm.robot
    robot.update(np.asarray(state["q"], dtype=float))
    links = ShapeProximity(collision_shapes(arm.source, robot), robot.frame_id(arm.ee_frame), self_collision=False)
    ee = np.asarray(state["ee_position"])
    obstacle = min(state["obstacles"], key=lambda o: float(np.linalg.norm(np.asarray(o["position"]) - ee)))
    position, radius = np.asarray(obstacle["position"], dtype=float), float(obstacle["radius"])
    for _ in range(4):  # the nearest link point moves as the sphere does: a few steps settle it
        scene = Obstacles()
        scene.add(position, radius)
        found = links.measure(robot, scene, 0.0, 0.0, True)
        position = found.witness + found.normal * (radius + gap)
    api.put(f"/api/obstacles/{obstacle['id']}", json={"position": position.tolist()}).raise_for_status()
    log.info(
        "obstacle %s moved to %s, %.3f m from the nearest link (eps1 %.3f, the links' own gap %.3f)",
        obstacle["id"],
        position.round(3).tolist(),
        gap,
        eps1,
        state["d_minimal"],
    )


def meshes_drawn(page: Any) -> bool:
    """Whether the browser holds the arm's visual meshes (they load in a worker thread after the page opens)."""
    nodes = page.evaluate("() => { const t = window.__viserSceneTree; return t ? Object.keys(t.getState()) : []; }")
    return any(n.startswith("/robot/visual/") for n in nodes)


def take(api: httpx.Client, out: Path, settle: float, width: int, height: int, meshes: bool) -> dict[str, Any]:
    """Open the page, dismiss the software-WebGL notice, wait for the arm's meshes (`meshes`), let the plots fill,
    and save the picture."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="tb-screenshot-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), args=FLAGS, viewport={"width": width, "height": height}
            )
            page = context.new_page()
            page.goto(str(api.base_url))
            page.get_by_role("button", name="Pause").wait_for(timeout=60_000)
            notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
            with contextlib.suppress(Exception):  # a machine with a GPU shows no notice
                notice.wait_for(timeout=10_000)
                notice.locator("button").click()
                notice.wait_for(state="detached", timeout=10_000)
            if meshes:
                wait(lambda: meshes_drawn(page), 120.0, "the arm's visual meshes in the browser")
            time.sleep(settle)

            def at_rate() -> dict[str, Any] | None:
                loop = api.get("/api/health").json()["loop"]
                return loop if loop["rate_hz"] >= RATE_SHARE * loop["target_hz"] else None

            loop = wait(at_rate, 60.0, f"the loop at {RATE_SHARE:.0%} of its rate")
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            context.close()
            return loop
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--out", type=Path, default=Path("docs/screenshot.png"))
    parser.add_argument("--settle", type=float, default=12.0, help="seconds for the arm and the plots to settle")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=860)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not CHROMIUM.is_file():
        parser.error(f"{CHROMIUM} is missing: run scripts/bootstrap --test (it installs Debian's chromium)")
    with served(args.scenario) as api:
        stage_avoidance(api)
        meshes = scenarios.load_config(args.scenario).get("kind") == "arm-teleop"
        loop = take(api, args.out, args.settle, args.width, args.height, meshes)
    log.info(
        "%s written: loop %.0f Hz (target %.0f), step %.0f us median, %d overruns in %d steps",
        args.out,
        loop["rate_hz"],
        loop["target_hz"],
        loop["step_us_median"],
        loop["overruns"],
        loop["steps"],
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
