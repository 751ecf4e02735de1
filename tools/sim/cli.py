"""`pothole sim render` and `pothole sim play` (the command module of `pothole sim`)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from edge.config import load_config
from edge.config.schema import Config
from edge.logs import setup_logging

log = logging.getLogger("tools.sim")

DEFAULT_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "default.toml"


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    r = sub.add_parser("render", help="render a drive folder from a scenario (or a random one)")
    r.add_argument("scenario", nargs="?", help="scenario TOML (default: the shipped default.toml)")
    r.add_argument("--out", required=True, help="drive folder to write (emptied first)")
    r.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    r.add_argument("--random", type=int, metavar="N", default=None, help="a random road with N potholes")
    r.add_argument("--speed-mph", type=float, default=30.0, help="speed of a random drive (0-70)")
    r.add_argument("--length-m", type=float, default=None, help="road length of a random drive")
    r.add_argument("--sensors", default="truth,gnss,can,lidar,camera", help="comma list of what to render")
    r.add_argument("--camera-frames", type=int, default=None, help="render only the first N camera frames")
    p = sub.add_parser("play", help="emit a drive folder into the real interfaces (the drive's one clock)")
    p.add_argument("drive", help="drive folder written by sim render")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--no-camera", action="store_true", help="do not start the camera driver's playback")
    p.add_argument("--ready-file", default=None, help="touch this file once every interface is up")
    p.add_argument(
        "--driver-cpus",
        default=None,
        metavar="LIST",
        help="confine the camera driver it starts to these CPUs, e.g. 1 or 2,3 (what `eval --cpus` gives the "
        "vehicle; play itself keeps its own)",
    )
    p.add_argument(
        "--device-wait",
        type=float,
        default=10.0,
        help="seconds to wait for the CAN driver to open its channel before the drive starts",
    )


def _config(args: argparse.Namespace) -> Config:
    if args.config:
        return load_config(args.config)
    return load_config(str(Path(__file__).resolve().parents[2] / "edge" / "data" / "sim-vehicle.toml"))


def run(args: argparse.Namespace) -> int:
    setup_logging("sim", str(args.log_level))
    from dataclasses import replace

    from tools.sim.scenario import ScenarioError, load, random_scenario

    cfg = _config(args)
    if args.sim_command == "render":
        from tools.sim.render import render

        try:
            if args.random is not None:
                if not 0.0 <= args.speed_mph <= 70.0:
                    raise ScenarioError("--speed-mph must be 0..70")
                sc = random_scenario(args.random, args.seed or 0, args.speed_mph, args.length_m)
            else:
                sc = load(args.scenario or DEFAULT_SCENARIO)
                if args.seed is not None:
                    sc = replace(sc, seed=args.seed)
        except ScenarioError as e:
            log.error("%s", e)
            return 2
        sensors = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
        m = render(sc, cfg, Path(args.out), sensors, args.camera_frames)
        print(
            f"{args.out}: {m['duration_s']:.1f} s drive, {len(sc.potholes)} potholes, "
            f"{len(sc.distractors)} distractors; files: {', '.join(m['files'].values())}"
        )
        return 0
    from tools.sim.cpu_limit import CpuLimitError, parse_cpu_list
    from tools.sim.play import play

    try:
        driver_cpus = parse_cpu_list(args.driver_cpus) if args.driver_cpus is not None else None
    except CpuLimitError as e:
        log.error("--driver-cpus: %s", e)
        return 2
    return play(
        cfg,
        Path(args.drive),
        args.rate,
        camera=not args.no_camera,
        ready_file=args.ready_file,
        config_path=args.config,
        device_wait_s=args.device_wait,
        driver_cpus=driver_cpus,
    )
