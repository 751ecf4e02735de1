"""Free loopback ports for the simulated runs, the benchmarks, the throwaway PostgreSQL cluster and the tests."""

from __future__ import annotations

import socket

_HANDED_OUT: set[tuple[int, int]] = set()


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free 127.0.0.1 port of this socket kind, never one this process handed out before: the kernel may give
    the same ephemeral port to two consecutive binds once the first socket is closed (two processes then share an
    endpoint and the config check rightly refuses it)."""
    for _ in range(100):
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
        if (kind, port) not in _HANDED_OUT:
            _HANDED_OUT.add((kind, port))
            return port
    raise RuntimeError("no fresh free port in 100 tries")
