"""A pseudo-terminal pair with a stable symlink to its slave: a fake serial device for tests and replays.

``PtyLink(path)`` creates the pair and points ``path`` at the slave (/dev/pts/N). Bytes given to
:meth:`write` come out of the slave exactly (the slave is raw: no CR/LF translation, NULs pass).
:meth:`remove` simulates unplugging (the master closes, readers get an error, the link disappears);
:meth:`restore` plugs a fresh pair in behind the same link.
"""

from __future__ import annotations

import os
import select
import time
import tty
from pathlib import Path
from types import TracebackType


class PtyLink:
    def __init__(self, link_path: str | os.PathLike[str]) -> None:
        self.link = Path(link_path)
        self.master_fd = -1
        self.slave_fd = -1
        self.slave_name = ""
        self.restore()

    def restore(self) -> None:
        """(Re)create the pty pair and point the link at its slave (atomically)."""
        if self.master_fd >= 0:
            return
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        self.slave_name = os.ttyname(self.slave_fd)
        self.link.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(self.slave_name)
        os.replace(tmp, self.link)

    def write(self, data: bytes, timeout: float = 5.0) -> int:
        """Write all of ``data`` (waiting while the reader catches up); the bytes written."""
        if self.master_fd < 0:
            raise OSError("pty link is unplugged")
        view = memoryview(data)
        deadline = time.monotonic() + timeout
        done = 0
        while done < len(view):
            _, ready, _ = select.select([], [self.master_fd], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise TimeoutError(f"pty {self.slave_name}: reader did not take {len(view) - done} bytes")
            done += os.write(self.master_fd, view[done : done + 1024])
        return done

    def drain_input(self) -> bytes:
        """Bytes the reader wrote back to the device (none expected from an NMEA reader)."""
        if self.master_fd < 0:
            return b""
        out = b""
        while select.select([self.master_fd], [], [], 0)[0]:
            try:
                chunk = os.read(self.master_fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
        return out

    def close(self) -> None:
        """Close both ends (the link stays, dangling)."""
        for fd in (self.master_fd, self.slave_fd):
            if fd >= 0:
                os.close(fd)
        self.master_fd = self.slave_fd = -1

    def remove(self) -> None:
        """Unplug: close the pair and remove the link."""
        self.close()
        if self.link.is_symlink():
            self.link.unlink()

    def __enter__(self) -> PtyLink:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.remove()
