"""Starting and ending policy servers in tests: 127.0.0.1 only, bounded waits, ended by their own pid."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


class Server:
    """A server process started from `args` (`-m MODULE ...`), with a ready file it writes its port into."""

    def __init__(self, args: list[str], folder: Path, name: str, timeout: float = 240.0) -> None:
        self.ready = folder / f"{name}.port"
        self.ready.unlink(missing_ok=True)
        self.log = folder / f"{name}.log"
        self.args = args
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen([sys.executable, *args, "--ready-file", str(self.ready)], cwd=str(REPO),
                                         stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ))
        deadline = time.monotonic() + timeout
        while not self.ready.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"server {name} did not start: {self.log.read_text()[-2000:]}")
            time.sleep(0.1)
        self.port = int(self.ready.read_text())

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=30)


def rcrm_serve(folder: Path, *serve_args: str, name: str = "rcrm-serve") -> Server:
    return Server(["-m", "harness.cli", "serve", "--port", "0", *serve_args], folder, name)


def plain_server(folder: Path, *extra: str, port: int = 0, name: str = "openpi-test") -> Server:
    return Server(["-m", "tests.openpi_test_server", "--port", str(port), "--log", str(folder / f"{name}.jsonl"),
                   "--dump", str(folder / f"{name}.npz"), *extra], folder, name)


def free_port() -> int:
    """A port nobody listens on (bound, then released)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
