"""`pothole echo KEYEXPR`: each decoded message as one JSON line on stdout."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from edge.bus import Bus, Subscription
from edge.cli.common import CliError, config_from, fail, tool_logging
from edge.keys import PREFIX
from edge.messages import Message, to_jsonable
from edge.messages.jsonview import arrays_of

log = logging.getLogger("edge.echo")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("keyexpr", help="a key expression; without 'pothole/' it is relative to pothole/v1/<vehicle>/")
    parser.add_argument("--count", type=int, default=None, help="stop after N messages")
    parser.add_argument("--timeout", type=float, default=None, help="stop after S seconds")
    parser.add_argument(
        "--save", metavar="DIR", default=None, help="also save each message's arrays as DIR/<seq>/<field>.npy"
    )


def full_keyexpr(keyexpr: str, vehicle: str) -> str:
    return keyexpr if keyexpr.startswith("pothole/") else f"{PREFIX}/{vehicle}/{keyexpr.lstrip('/')}"


def run(args: argparse.Namespace) -> int:
    tool_logging(args, "echo")
    try:
        cfg = config_from(args)
    except CliError as exc:
        return fail(str(exc))
    keyexpr = full_keyexpr(args.keyexpr, cfg.vehicle.id)
    save = Path(args.save) if args.save else None
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    got = 0
    with Bus(cfg, None) as bus:
        sub: Subscription[Message] = bus.subscribe(keyexpr, None, depth=10_000)
        log.info("listening keyexpr=%s", keyexpr)
        try:
            while args.count is None or got < args.count:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    break
                item = sub.recv(timeout=min(remaining, 0.5) if remaining is not None else 0.5)
                if item is None:
                    continue
                line = {"key": item.key, **to_jsonable(item.msg)}
                sys.stdout.write(json.dumps(line, separators=(",", ":")) + "\n")
                sys.stdout.flush()
                if save is not None:
                    folder = save / str(item.msg.seq)
                    folder.mkdir(parents=True, exist_ok=True)
                    for field, arr in arrays_of(item.msg).items():
                        np.save(folder / f"{field}.npy", arr.to_numpy())
                got += 1
        except KeyboardInterrupt:
            pass
        except BrokenPipeError:
            return 0
        if sub.decode_errors:
            log.warning("undecodable messages=%d last=%s", sub.decode_errors, sub.last_error)
    if args.count is not None and got < args.count:
        log.error("timed out with %d of %d messages", got, args.count)
        return 1
    return 0
