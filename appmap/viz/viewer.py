"""The Rerun viewer as a process: where its binary is, and starting it to listen on a port.

The SDK (:mod:`appmap.viz.rerun_bridge`) streams to these processes; nothing here imports
``rerun``, so the tests and the CLI find the same binary without loading the SDK.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlsplit

from appmap.errors import AppmapError

__all__ = ["rerun_binary", "loopback", "free_port", "start_rerun", "stop_rerun",
           "check_listening"]


def rerun_binary() -> str:
    """The ``rerun`` viewer binary that ships with rerun-sdk (in its ``rerun_cli`` package),
    else the ``rerun`` command beside this Python, else on PATH.

    The bundled binary comes first: the ``rerun`` command is a Python wrapper that starts it
    as a child, so stopping the wrapper would leave the viewer running.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        bundled = Path(spec.origin).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return str(bundled)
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
    """A viewer or server process of the rerun binary, listening where ``args`` say.

    It runs in a process group of its own, so that :func:`stop_rerun` stops it and whatever
    it started. When it exits at once (no display, port taken), the error carries the last
    line it wrote on stderr.
    """
    with tempfile.TemporaryFile(mode="w+b") as errors:
        proc = subprocess.Popen([rerun_binary(), *args], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=errors,
                                start_new_session=os.name != "nt")
        deadline = time.monotonic() + 0.5  # let it bind before the SDK connects (it retries)
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        if proc.poll() is not None:
            errors.seek(0)
            lines = [line.strip() for line in
                     errors.read().decode("utf-8", "replace").splitlines() if line.strip()]
            said = f": {lines[-1]}" if lines else ""
            raise AppmapError(f"the rerun viewer (rerun {' '.join(args)}) exited at once "
                              f"with status {proc.returncode}{said}")
    return proc


def stop_rerun(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Stop a process of :func:`start_rerun` and its process group (SIGTERM, then SIGKILL)."""
    if os.name == "nt":
        proc.terminate()
        proc.wait(timeout=timeout_s)
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)  # the whole group: a wrapper and its viewer
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout_s)


def check_listening(url: str, timeout_s: float = 2.0) -> None:
    """Refuse a viewer URL (``rerun+http://HOST:PORT/proxy``) where nothing accepts a TCP
    connection, before any work starts (the SDK would retry for seconds, then fail)."""
    try:
        parts = urlsplit(url)
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise AppmapError(f"--connect {url}: expected a viewer URL like "
                          "rerun+http://127.0.0.1:9876/proxy")
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise AppmapError(f"--connect {url}: no Rerun viewer answers at {host}:{port} "
                          f"({exc.strerror or exc}); start one with `rerun`, or use --spawn "
                          "or --rrd FILE") from None
