"""The Rerun viewer as a process: where its binary is, and starting it to listen on a port.

The SDK (:mod:`appmap.viz.rerun_bridge`) streams to these processes; nothing here imports
``rerun``, so the tests and the CLI find the same binary without loading the SDK.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from appmap.errors import AppmapError

__all__ = ["rerun_binary", "loopback", "free_port", "start_rerun"]


def rerun_binary() -> str:
    """The ``rerun`` viewer binary that ships with rerun-sdk: beside this Python, else on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if not found:
        raise AppmapError("the rerun viewer binary (from rerun-sdk) is not on PATH")
    return found


def loopback(bind: str) -> str:
    """The address to connect to a server bound to ``bind`` (a wildcard: this machine)."""
    return "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind


def free_port(bind: str) -> int:
    """A TCP port free on ``bind`` now."""
    with socket.socket() as sock:
        sock.bind((loopback(bind), 0))
        return int(sock.getsockname()[1])


def start_rerun(args: list[str]) -> subprocess.Popen:
    """A viewer or server process of the rerun binary, listening where ``args`` say."""
    proc = subprocess.Popen([rerun_binary(), *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(0.5)  # let it bind before the SDK connects (the SDK also retries)
    if proc.poll() is not None:
        raise AppmapError(f"rerun {' '.join(args)} exited at once (status {proc.returncode})")
    return proc
