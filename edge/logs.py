"""One event per line on stderr, in a form journald keeps (syslog priority prefix under systemd).

stdout is reserved for data; nothing here ever writes to it.
"""

from __future__ import annotations

import logging
import os
import sys
import time

_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


class OneLineFormatter(logging.Formatter):
    """``<ts> <LEVEL> <process> <logger>: <message>`` with newlines escaped, so one event is one line."""

    def __init__(self, process: str, journald: bool) -> None:
        super().__init__()
        self.process = process
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.exc_info:
            msg += " | " + self.formatException(record.exc_info)
        msg = msg.replace("\\", "\\\\").replace("\n", "\\n").replace("\r", "\\r")
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z"
        line = f"{ts} {record.levelname} {self.process} {record.name}: {msg}"
        if self.journald:
            return f"<{_PRIORITY.get(record.levelno, 6)}>{line}"
        return line


def setup_logging(process: str, level: str = "INFO") -> None:
    """Route all logging to stderr, one line per event; idempotent."""
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLineFormatter(process, journald=bool(os.environ.get("JOURNAL_STREAM"))))
    root.addHandler(handler)
    try:
        root.setLevel(level.upper())
    except ValueError:
        root.setLevel(logging.INFO)
        logging.getLogger("edge").warning("unknown log level %r, using INFO", level)
