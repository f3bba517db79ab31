"""Live viewing: --serve listens on 127.0.0.1 only, serves a web viewer and stops every process
it started on Ctrl-C; --connect streams to a running server and is refused at once when nothing
listens; --spawn says why the viewer could not start."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import psutil
import pytest

from appmap.viz.viewer import free_port, start_rerun, stop_rerun
from tests.conftest import DATA

ENV = {**os.environ, "CI": "1"}


def _listening(pid: int) -> list[tuple[str, int]]:
    out = []
    for proc in [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]:
        try:
            conns = proc.net_connections(kind="inet")
        except psutil.Error:
            continue
        out += [(c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN]
    return out


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_serve_binds_loopback_and_serves_the_web_viewer(stop: signal.Signals) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "appmap", "process", str(DATA / "office.mcap"),
                             "--serve"], stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        url = None
        deadline = time.time() + 120
        while time.time() < deadline:
            line = proc.stderr.readline()
            if "still serving at" in line:
                url = line.split("still serving at ")[1].split()[0]
                break
            if not line and proc.poll() is not None:
                break
        assert url, "appmap did not report a served recording"
        addresses = _listening(proc.pid)
        assert addresses, "no listening socket found"
        assert all(ip == "127.0.0.1" for ip, _ in addresses), addresses
        with urllib.request.urlopen(url.split("?")[0], timeout=30) as response:
            assert response.status == 200
        started = psutil.Process(proc.pid).children(recursive=True)
        assert started, "no viewer process found"
    finally:
        proc.send_signal(stop)  # to appmap's pid only, as `kill -INT PID` does
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"appmap did not stop on {stop.name}")
    assert proc.returncode == 0
    _, alive = psutil.wait_procs(started, timeout=10)
    for left in alive:
        left.kill()
    assert not alive, f"left running: {[p.cmdline() for p in alive]}"


def test_connect_with_nothing_listening_fails_at_once_in_one_line() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # free once closed: nothing listens there
    started = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "appmap", "process", str(DATA / "office.mcap"),
                          "--connect", f"rerun+http://127.0.0.1:{port}/proxy"],
                         capture_output=True, text=True, timeout=120, env=ENV)
    assert out.returncode == 1
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"no Rerun viewer answers at 127.0.0.1:{port}" in lines[0], lines
    assert "frames:" not in out.stdout + out.stderr  # refused before any work
    assert time.monotonic() - started < 60


def test_spawn_without_a_display_says_why() -> None:
    env = {k: v for k, v in ENV.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    out = subprocess.run([sys.executable, "-m", "appmap", "process", str(DATA / "office.mcap"),
                          "--spawn"], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr
    line = out.stderr.strip().splitlines()[-1]
    assert "viewer" in line and "exited at once" in line
    assert "DISPLAY" in line, line  # the viewer's own reason, not only its status


def test_stop_rerun_stops_the_whole_process_group() -> None:
    server = start_rerun(["--serve-grpc", "--bind", "127.0.0.1", "--port",
                          str(free_port("127.0.0.1"))])
    group = [psutil.Process(server.pid), *psutil.Process(server.pid).children(recursive=True)]
    stop_rerun(server)
    _, alive = psutil.wait_procs(group, timeout=10)
    assert not alive


def test_connect_streams_to_a_running_server() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = start_rerun(["--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)])
    try:
        time.sleep(0.5)
        out = subprocess.run([sys.executable, "-m", "appmap", "process",
                              str(DATA / "office.mcap"), "--connect",
                              f"rerun+http://127.0.0.1:{port}/proxy"],
                             capture_output=True, text=True, timeout=120, env=ENV,
                             check=False)
        assert out.returncode == 0, out.stderr
    finally:
        stop_rerun(server)
