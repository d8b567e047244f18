"""Command line: `tb-demo list`, `tb-demo robots`, `tb-demo run NAME ...` (headless, trace + figure), `tb-demo sweep
SPEC ...` (a parameter study: many headless runs in parallel, a table and figures), `tb-demo compare NAME --b
KEY=VALUE` (two configurations side by side), `tb-demo record NAME ...` (a replay that plays in a browser without a
server), `tb-demo serve ...` (a scenario, a catalogue arm with `--robot`, or any arm with `--urdf`)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

from tb_core.scenario import files as scenarios

log = logging.getLogger("tb-demo")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tb-demo", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    sub.add_parser("list", help="name every scenario with a one-line description")
    sub.add_parser("robots", help="the arms of example-robot-data that `serve --robot NAME` runs")

    run = sub.add_parser("run", help="run a scenario headless into a trace (CSV) and a figure (PNG)")
    run.add_argument("name", help="scenario name (see `tb-demo list`)")
    run.add_argument("--duration", type=float, help="seconds to simulate (default: the scenario's)")
    run.add_argument("--out", type=Path, help="trace CSV path (default: out/NAME.csv)")
    run.add_argument("--plot", type=Path, help="figure PNG path (default: out/NAME.png)")
    run.add_argument("--no-plot", action="store_true", help="skip the figure")
    run.add_argument(
        "--hierarchy",
        action="store_true",
        help="add the hierarchy inspector's columns per level to the trace (h_<level>_<field>; slower)",
    )
    _overrides_flag(run, "--set", "overrides", "override a number of the scenario file, e.g. --set gains.Kp=60")

    sweep = sub.add_parser("sweep", help="run a parameter study (a sweep spec) headless into a table and figures")
    sweep.add_argument("spec", help="sweep spec: a JSON file, or the name of one in assets/sweeps")
    sweep.add_argument("--out", type=Path, help="the study's folder (default: out/sweeps/NAME); run again to resume")
    sweep.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    sweep.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run on Ray instead: 'auto' (the cluster running here), an address, or 'local' (a cluster of its own)",
    )
    sweep.add_argument("--keep-traces", action="store_true", help="keep every run's trace (DIR/traces/CASE_ID.csv)")
    sweep.add_argument("--plot", action="store_true", help="draw each figure of merit against the varied parameters")

    compare = sub.add_parser(
        "compare", help="run a scenario twice, as it is (or --a) and with --b, into both traces and one figure"
    )
    compare.add_argument("name", help="scenario name (see `tb-demo list`)")
    for flag, which in (("--a", "the first run (default: the scenario as it is)"), ("--b", "the second run")):
        _overrides_flag(compare, flag, flag[2:], f"an override of {which}, as `run --set`")
    compare.add_argument("--duration", type=float, help="seconds to simulate (default: the scenario's headless run)")
    compare.add_argument("--out", type=Path, help="folder of a.csv, b.csv and compare.png (default: out/compare/NAME)")

    record = sub.add_parser(
        "record", help="run a scenario headless into a replay that plays in any browser (a folder, no server)"
    )
    record.add_argument("name", help="scenario name (see `tb-demo list`)")
    record.add_argument("--out", type=Path, help="the replay's folder (default: out/replays/NAME)")
    record.add_argument("--duration", type=float, help="seconds to simulate (default: the scenario's headless run)")
    record.add_argument("--fps", type=int, default=30, help="frames per second of the replay (1..60, default 30)")
    record.add_argument("--overwrite", action="store_true", help="replace the folder if it exists and is not empty")
    _overrides_flag(record, "--set", "overrides", "override a number of the scenario file, as `run --set`")

    serve = sub.add_parser("serve", help="start the live teleoperation server (viser page + API)")
    serve.add_argument("--host", default="127.0.0.1", help="interface to bind (default: loopback only)")
    serve.add_argument("--port", type=int, default=8080)
    serve.add_argument("--scenario", default="lwr-teleop")
    serve.add_argument("--robot", help="serve the arm's NAME-teleop scenario (see `tb-demo robots`)")
    serve.add_argument("--urdf", type=Path, help="serve any arm from its URDF, with both controllers (arm-teleop)")
    serve.add_argument("--ee", help="the end-effector frame of --urdf (default: its last link)")
    serve.add_argument(
        "--package-dir",
        dest="package_dirs",
        action="append",
        default=[],
        type=Path,
        metavar="DIR",
        help="a folder that package:// mesh paths of --urdf resolve in (repeatable)",
    )
    serve.add_argument("--token", help="the token clients must send (default: none on loopback, else generated)")
    serve.add_argument("--no-token", action="store_true", help="ask no token even off loopback (warns)")
    serve.add_argument(
        "--allowed-host",
        dest="allowed_hosts",
        action="append",
        default=[],
        metavar="NAME",
        help="a Host name the server answers to besides its address and localhost (repeatable)",
    )
    serve.add_argument(
        "--allow-origin",
        dest="allow_origins",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="a web origin (https://example.org) that may call the API, with CORS (repeatable)",
    )
    serve.add_argument(
        "--sessions",
        choices=("shared", "per-visitor"),
        help="one session for everyone (default on loopback), or one per visitor (default elsewhere)",
    )
    serve.add_argument("--max-sessions", type=int, help="per-visitor seats (default: from the cores)")
    serve.add_argument(
        "--idle-timeout",
        type=float,
        default=600.0,
        help="seconds before an idle visitor's session is closed (default 600)",
    )
    serve.add_argument(
        "--page-grace",
        type=float,
        default=60.0,
        help="seconds a visitor's session keeps its seat once its pages have all closed, with no request or stream "
        "(default 60)",
    )
    serve.add_argument(
        "--join-key",
        help="per visitor, the key of the join link (/join/KEY), kept across restarts: 16 to 128 of A-Z a-z 0-9 - _ "
        "(default: $TB_DEMO_JOIN_KEY, else a new one at each start)",
    )

    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    # viser's websocket server logs its internal loopback port, which is not the one to open
    logging.getLogger("websockets").setLevel(logging.WARNING)
    if args.command == "list":
        try:
            described = scenarios.describe()
        except LookupError as exc:  # a catalogue without its scenario files: say where it looked
            print(f"tb-demo list: {exc.args[0] if exc.args else exc}", file=sys.stderr)
            return 2
        for name, description in described:
            print(f"{name:26s} {description}")
        return 0
    if args.command == "robots":
        return _robots()
    if args.command == "run":
        return _run(args)
    if args.command == "sweep":
        return _sweep(args)
    if args.command == "record":
        return _record(args)
    if args.command == "compare":
        return _compare(args)
    try:
        scenario = _served_scenario(args)
    except (KeyError, ValueError, LookupError) as exc:
        print(f"tb-demo serve: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    from app.server import serve as serve_main
    from app.visitors import JOIN_KEY_ENV

    code = serve_main(
        host=args.host,
        port=args.port,
        scenario=scenario,
        token=args.token,
        no_token=args.no_token,
        allowed_hosts=tuple(args.allowed_hosts),
        allow_origins=tuple(args.allow_origins),
        sessions=args.sessions,
        max_sessions=args.max_sessions,
        idle_timeout=args.idle_timeout,
        page_grace=args.page_grace,
        join_key=args.join_key if args.join_key is not None else os.environ.get(JOIN_KEY_ENV) or None,
    )
    # the server and its loop processes are stopped; the interpreter's teardown (joining viser's callback threads,
    # one of which may wait on the loop) can take seconds that SIGTERM does not have
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)


def _overrides_flag(parser: argparse.ArgumentParser, flag: str, dest: str, help: str) -> None:
    """A repeatable KEY=VALUE flag of scenario-file overrides (`files.apply_overrides` reads them)."""
    parser.add_argument(flag, dest=dest, action="append", default=[], metavar="KEY=VALUE", help=f"{help} (repeatable)")


def _robots() -> int:
    from tb_core.robot.catalog import INSTALL_HINT, available

    arms = available()
    for arm, installed in arms:
        state = f"tb-demo serve --robot {arm.name}" if installed else "not installed"
        print(f"{arm.name:8s} {arm.description:48s} EE {arm.ee:16s} {state}")
    if not all(installed for _, installed in arms):
        print(f"the robots are an optional extra: {INSTALL_HINT}")
    return 0


def _served_scenario(args: argparse.Namespace) -> str:
    """The scenario `serve` runs, built once here so that a bad robot fails before the server starts."""
    if args.robot is not None and args.urdf is not None:
        raise ValueError("--robot and --urdf each pick the robot: give one")
    if (args.ee is not None or args.package_dirs) and args.urdf is None:
        raise ValueError("--ee and --package-dir describe a --urdf robot")
    scenario = args.scenario
    if args.robot is not None:
        from tb_core.robot.catalog import arm

        scenario = f"{arm(args.robot).name}-teleop"
    elif args.urdf is not None:
        scenario = _urdf_scenario(args.urdf, args.ee, args.package_dirs)
    scenarios.load(scenario)
    return scenario


def _urdf_scenario(urdf: Path, ee: str | None, package_dirs: list[Path]) -> str:
    """An arm-teleop scenario file for a URDF, in a folder of its own that the scenarios (and the loop's process)
    read; its name."""
    import json
    import re
    import tempfile

    name = "urdf-" + re.sub(r"[^A-Za-z0-9_-]+", "-", urdf.stem)
    robot: dict[str, object] = {"urdf": str(urdf.resolve()), "package_dir": [str(d.resolve()) for d in package_dirs]}
    if ee is not None:
        robot["ee"] = ee
    folder = Path(tempfile.mkdtemp(prefix="tb-demo-urdf-"))
    (folder / f"{name}.json").write_text(json.dumps({"name": name, "kind": "arm-teleop", "robot": robot}))
    scenarios.add_folder(folder)
    return name


def _run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides)
    try:
        config = scenarios.load_config(args.name)
        duration = args.duration if args.duration is not None else scenarios.headless_duration(config)
        overrides.append(f"duration={duration}")
        sim = scenarios.load(args.name, overrides)
    except (KeyError, ValueError, LookupError) as exc:
        print(f"tb-demo run: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    out = args.out or Path("out") / f"{args.name}.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    t0 = time.perf_counter()
    with tqdm(total=sim.n_steps, desc=args.name, unit="step", disable=None, file=sys.stderr) as bar:
        if args.hierarchy:
            from tb_core.inspect import run_with_hierarchy

            trace = run_with_hierarchy(sim, progress=bar.update)
        else:
            trace = sim.run(progress=bar.update)
    wall = time.perf_counter() - t0
    trace.to_csv(out)
    log.info(
        "%s: %d steps in %.2f s (%.0f steps/s), trace %s",
        args.name,
        trace.n_rows,
        wall,
        trace.n_rows / wall if wall > 0 else float("inf"),
        out,
    )
    if not args.no_plot:
        from tb_core.scenario.figures import plot_trace

        png = args.plot or out.with_suffix(".png")
        png.parent.mkdir(parents=True, exist_ok=True)
        plot_trace(sim, trace, png)
        log.info("figure %s", png)
    return 0


def _compare(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tb_core.scenario.compare import compare, plot_comparison

    if not args.b:
        print("tb-demo compare: --b KEY=VALUE names what the second run changes", file=sys.stderr)
        return 2
    try:
        with tqdm(desc=args.name, unit="step", disable=None, file=sys.stderr) as bar:
            comparison = compare(args.name, args.b, args.a, duration=args.duration, progress=bar)
    except (KeyError, ValueError, LookupError) as exc:
        print(f"tb-demo compare: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    folder = args.out or Path("out") / "compare" / args.name
    folder.mkdir(parents=True, exist_ok=True)
    comparison.a.to_csv(folder / "a.csv")
    comparison.b.to_csv(folder / "b.csv")
    plot_comparison(comparison, folder / "compare.png")
    ee, joints = comparison.ee_apart(), comparison.joints_apart()
    log.info(
        "%s: EE apart at most %.4f m (%.4f at the end), joints at most %.4f rad (%.4f); %s",
        args.name,
        ee.max(),
        ee[-1],
        joints.max(),
        joints[-1],
        folder,
    )
    return 0


def _record(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from app.recording import record

    folder = args.out or Path("out") / "replays" / args.name
    try:
        with tqdm(desc=args.name, unit="step", disable=None, file=sys.stderr) as bar:
            made = record(
                args.name,
                folder,
                duration=args.duration,
                fps=args.fps,
                overrides=args.overrides,
                overwrite=args.overwrite,
                progress=bar,
            )
    except (KeyError, ValueError, LookupError) as exc:
        print(f"tb-demo record: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    log.info("open %s in a browser (or serve the folder from any web server)", made.folder / "index.html")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from tb_core.sweep.spec import load_spec

    try:
        spec = load_spec(args.spec)
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {args.workers}")
    except (ValueError, LookupError) as exc:
        print(f"tb-demo sweep: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    from concurrent.futures.process import BrokenProcessPool

    from tb_core.sweep.results import TABLE_CSV, TABLE_PARQUET
    from tb_core.sweep.runner import ClusterError, run_sweep

    folder = args.out or Path("out") / "sweeps" / spec.name
    try:
        outcome = run_sweep(spec, folder, workers=args.workers, ray=args.ray, keep_traces=args.keep_traces)
    except ClusterError as exc:  # Ray missing or unreachable
        print(f"tb-demo sweep: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tb-demo sweep: interrupted; the finished runs are in {folder}: run again to resume", file=sys.stderr)
        return 130
    except BrokenProcessPool as exc:  # a worker killed (out of memory, a signal): its runs have no row yet
        print(
            f"tb-demo sweep: a worker died ({exc}); the finished runs are in {folder}: run again to resume",
            file=sys.stderr,
        )
        return 1
    not_ok = [r for r in outcome.rows if r["status"] != "ok"]
    log.info(
        "%s: %d runs (%d run now in %.1f s, %d from before), %d not ok; table %s, %s",
        spec.name,
        len(outcome.rows),
        outcome.ran,
        outcome.wall_time,
        outcome.reused,
        len(not_ok),
        folder / TABLE_PARQUET,
        folder / TABLE_CSV,
    )
    for row in not_ok[:5]:
        log.warning("case %d (%s): %s: %s", row["case"], row["scenario"], row["status"], row["error"])
    if args.plot:
        from tb_core.sweep.plots import plot_sweep

        for path in plot_sweep(outcome.rows, spec.vary.varied_keys(), folder, spec.name):
            log.info("figure %s", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
