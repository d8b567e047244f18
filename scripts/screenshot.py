"""The README's pictures, taken the way a user sees the page: a real `tb-demo serve`, a real headless Chromium.

The scene is set through the API first: on an arm scenario the obstacle nearest to the arm is moved to sit between
the avoidance task's two distances (eps1 < d < eps2) from the critical link (on a URDF arm whose own links are
nearest to each other, nearer than they are), so that the picture shows the relaxed avoidance at work next to the
pointing cone and the live plots; a URDF arm's picture waits for its visual meshes. The software-WebGL notice
that headless Chromium raises is dismissed as a user would dismiss it, and the picture is taken only once the loop
runs at its rate. The scene is drawn at full size (viser's `fixedDpr=1`), not at the lower resolution viser picks
for a slow, software-rendered page. `--handles` ticks the page's "Drag handles" first. `--instruments` shows the
teaching instruments (issue 24): the page's "Hierarchy inspector" (its "Inspect live" ticked), "Compare with..." and
"Record a replay" folders opened, then a ghost of the other controller turned on through the API and a 15 cm target
move that the two follow (`--settle 1` takes the picture while they are still apart).

`--full-server` takes the page a visitor meets on a full per-visitor server instead: two seats, both taken through
the API, one by a session whose owner lets visitors watch it.

    .venv/bin/python scripts/screenshot.py [--scenario lwr-teleop] [--out docs/screenshot.png]
    .venv/bin/python scripts/screenshot.py --scenario panda-teleop --out docs/panda.png
    .venv/bin/python scripts/screenshot.py --instruments --settle 1 --height 1000 --out docs/instruments.png
    .venv/bin/python scripts/screenshot.py --full-server --width 1000 --height 300 --out docs/full-server.png

Run it from the checkout (the server runs as `python -m app.cli`, the checkout's code). Needs the test extra
(playwright) and Debian's chromium at /usr/bin/chromium (`scripts/bootstrap --test`).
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
FULL_SIZE = 1  # the scene's render scale (viser's fixedDpr): one device pixel per CSS pixel, as a user sees it
FULL_SEATS = 2  # the seats of the full server's picture (the default on two cores)
GHOST = {"controller": "set-based"}  # the other controller of lwr-teleop and of the arm-teleop arms (TPM first)


def wait(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.2)
    return value


@contextlib.contextmanager
def served(scenario: str, *options: str) -> Iterator[httpx.Client]:
    """`tb-demo serve` (the checkout's) on a free loopback port with `options`, stopped on exit."""
    port = free_port()
    command = [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--scenario", scenario, *options]
    server = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        with httpx.Client(
            base_url=f"http://127.0.0.1:{port}", timeout=120.0
        ) as api:  # a per-visitor host starts in tens of seconds on loaded cores

            def healthy() -> bool:
                if server.poll() is not None:
                    raise RuntimeError(f"tb-demo serve exited: {server.stderr.read() if server.stderr else ''}")
                with contextlib.suppress(httpx.HTTPError):
                    return api.get("/api/health").json()["status"] == "ok"
                return False

            wait(healthy, 180.0, "the server")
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


def stage_ghost(api: httpx.Client) -> None:
    """A ghost of the other controller (GHOST), then a 15 cm target move that the two follow each their own way."""
    api.put("/api/ghost", json={"overrides": GHOST}).raise_for_status()
    target = api.get("/api/state").json()["target_position"]
    api.put("/api/target", json={"position": [target[0], target[1] - 0.15, target[2] + 0.1]}).raise_for_status()
    log.info("ghost on with %s, the target moved 15 cm", GHOST)


def open_instruments(page: Any) -> None:
    """Close the task stack's folder (open by default, it pushes the instruments below the fold), open the
    instruments' folders of the panel and tick the inspector's "Inspect live"."""
    page.get_by_text("Task stack (top priority first)", exact=True).first.click(force=True)
    for folder in ("Hierarchy inspector", "Compare with...", "Record a replay"):
        page.get_by_text(folder, exact=True).first.click(force=True)  # the panel moves as it updates
    page.get_by_label("Inspect live", exact=True).check(force=True)
    page.mouse.move(1, 1)  # off the checkbox, whose tooltip would cover the inspector's heading


def meshes_drawn(page: Any) -> bool:
    """Whether the browser holds the arm's visual meshes (they load in a worker thread after the page opens)."""
    nodes = page.evaluate("() => { const t = window.__viserSceneTree; return t ? Object.keys(t.getState()) : []; }")
    return any(n.startswith("/robot/visual/") for n in nodes)


@contextlib.contextmanager
def browser_page(width: int, height: int) -> Iterator[Any]:
    """A page of a headless Chromium of its own fresh profile, closed and removed on exit."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="tb-screenshot-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), args=FLAGS, viewport={"width": width, "height": height}
            )
            try:
                page = context.new_page()
                page.set_default_timeout(180_000)  # a software-rendered page on loaded cores answers slowly
                yield page
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def take(
    api: httpx.Client,
    out: Path,
    settle: float,
    size: tuple[int, int],
    meshes: bool,
    handles: bool,
    instruments: bool = False,
) -> dict[str, Any]:
    """Open the page at full render size, dismiss the software-WebGL notice, wait for the arm's meshes (`meshes`),
    tick "Drag handles" (`handles`), open the instruments' folders (`instruments`), let the plots fill, and save the
    picture."""
    with browser_page(*size) as page:
        page.goto(f"{api.base_url}?fixedDpr={FULL_SIZE}")
        page.get_by_role("button", name="Pause").wait_for()
        notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
        with contextlib.suppress(Exception):  # a machine with a GPU shows no notice
            notice.wait_for(timeout=10_000)
            notice.locator("button").click()
            notice.wait_for(state="detached", timeout=10_000)
        if meshes:
            wait(lambda: meshes_drawn(page), 180.0, "the arm's visual meshes in the browser")
        if handles:
            page.get_by_label("Drag handles", exact=True).check()
        if instruments:
            open_instruments(page)
            stage_ghost(api)  # with the page open: it draws both moves and their trails
        time.sleep(settle)

        def at_rate() -> dict[str, Any] | None:
            loop = api.get("/api/health").json()["loop"]
            return loop if loop["rate_hz"] >= RATE_SHARE * loop["target_hz"] else None

        loop = wait(at_rate, 60.0, f"the loop at {RATE_SHARE:.0%} of its rate")
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out))
        return loop


def take_full_server(out: Path, size: tuple[int, int]) -> None:
    """A per-visitor server with FULL_SEATS seats, taken through the API (the first session lets visitors watch it),
    and the page a further visitor gets."""
    with served("lwr-teleop", "--sessions", "per-visitor", "--max-sessions", str(FULL_SEATS)) as api:
        for i in range(FULL_SEATS):
            body = {"scenario": "lwr-teleop", "watchable_when_full": i == 0}
            wait(lambda body=body: api.post("/api/sessions", json=body).status_code == 201, 120.0, "a seat")
        with browser_page(*size) as page:
            answer = page.goto(str(api.base_url))
            if answer is None or answer.status != 503:
                raise RuntimeError(f"the server is not full: {None if answer is None else answer.status}")
            page.locator("#watchable").wait_for(timeout=20_000)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
    log.info("%s written: the page of a server with its %d seats taken", out, FULL_SEATS)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--out", type=Path, default=Path("docs/screenshot.png"))
    parser.add_argument("--settle", type=float, default=12.0, help="seconds for the arm and the plots to settle")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=860)
    parser.add_argument("--handles", action="store_true", help='tick "Drag handles" before the picture')
    parser.add_argument("--full-server", action="store_true", help="the page of a full per-visitor server")
    parser.add_argument("--instruments", action="store_true", help="a ghost on, the instruments' folders open")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not CHROMIUM.is_file():
        parser.error(f"{CHROMIUM} is missing: run scripts/bootstrap --test (it installs Debian's chromium)")
    if args.full_server:
        take_full_server(args.out, (args.width, args.height))
        return 0
    with served(args.scenario) as api:
        stage_avoidance(api)
        meshes = scenarios.load_config(args.scenario).get("kind") == "arm-teleop"
        size = (args.width, args.height)
        loop = take(api, args.out, args.settle, size, meshes, args.handles, args.instruments)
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
