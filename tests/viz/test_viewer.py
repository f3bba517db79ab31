"""Live viewing: --serve listens on 127.0.0.1 only and serves a web viewer; --connect streams
to a running server."""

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

from appmap.viz.viewer import rerun_binary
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


def test_serve_binds_loopback_and_serves_the_web_viewer() -> None:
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
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail("appmap did not stop on Ctrl-C")
    assert proc.returncode == 0


def test_connect_streams_to_a_running_server() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port",
                               str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=ENV)
    try:
        time.sleep(1.0)
        out = subprocess.run([sys.executable, "-m", "appmap", "process",
                              str(DATA / "office.mcap"), "--connect",
                              f"rerun+http://127.0.0.1:{port}/proxy"],
                             capture_output=True, text=True, timeout=120, env=ENV,
                             check=False)
        assert out.returncode == 0, out.stderr
    finally:
        server.terminate()
        server.wait(timeout=10)
