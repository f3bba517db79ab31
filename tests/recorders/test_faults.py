"""The capture loop under faults: a slow writer, a lost camera, signals, SIGKILL, a full disk.

Every log left behind is read back with Replay (and with mcap's own stream reader to know what
the complete chunks hold), and recovered logs pass ``rerun mcap check``.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from appmap.image.camera import CameraModel
from appmap.log.ros import IMAGE
from appmap.log.scan import LogScanner
from appmap.log.recover import recover_log
from appmap.log.replay import Replay
from recorders.capture import RECORDING_METADATA, StopReason, record_camera
from recorders.errors import CameraLost
from recorders.opencv_driver import OpenCVDriver
from appmap.viz.viewer import rerun_binary
from tests.conftest import ROOT
from tests.synthetic import smooth_panorama

RERUN = rerun_binary()
ROWS, COLS = 56, 256
CAM = CameraModel.panoramic(ROWS, COLS, -30, 30)
TOPIC = "/camera/omni/image_raw"


class SyntheticCamera:
    """A live frame source: numbered frames at ``rate_hz``; after ``lose_after`` frames it
    raises CameraLost, as a driver does when its device disappears."""

    live = True

    def __init__(self, rate_hz: float = 500.0, lose_after: int | None = None,
                 shape: tuple[int, ...] = (ROWS, COLS), action_after: int | None = None,
                 action=None) -> None:
        self.period = 1.0 / rate_hz
        self.lose_after = lose_after
        self.shape = shape
        self.action_after = action_after
        self.action = action
        self.description = f"synthetic:{rate_hz:g}Hz"
        self.count = 0
        self.closed = False

    def open(self) -> None:
        self._next = time.monotonic()

    def read(self) -> tuple[int, np.ndarray] | None:
        if self.lose_after is not None and self.count >= self.lose_after:
            raise CameraLost(f"synthetic camera unplugged after {self.count} frames")
        if self.action_after is not None and self.count == self.action_after:
            self.action()
        self._next += self.period
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        image = np.full(self.shape, self.count % 256, np.uint8)
        self.count += 1
        return time.time_ns(), image

    def close(self) -> None:
        self.closed = True


def complete_chunk_images(path: Path) -> int:
    """Image messages inside the chunks that were written completely, by mcap's own reader."""
    image_channels: set[int] = set()
    count = 0
    with path.open("rb") as fh:
        records = StreamReader(fh, skip_magic=False, emit_chunks=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception:  # noqa: BLE001 - the cut end of a killed log
                break
            try:
                inner = breakup_chunk(record) if isinstance(record, Chunk) else [record]
            except Exception:  # noqa: BLE001 - a chunk still being written (read while the
                break          # recorder writes it: its bytes are not all there yet)
            for item in inner:
                if isinstance(item, Channel) and item.topic == TOPIC:
                    image_channels.add(item.id)
                elif isinstance(item, Message) and item.channel_id in image_channels:
                    count += 1
    return count


def noise_sequence(folder: Path, n: int, seed: int = 0) -> list[np.ndarray]:
    """Grey frames of uniform noise (zstd cannot shrink them: the log grows predictably)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    frames = [rng.integers(0, 256, (ROWS, COLS), dtype=np.uint8) for _ in range(n)]
    for i, image in enumerate(frames):
        cv2.imwrite(str(folder / f"f_{i:03d}.png"), image)
    return frames


def smooth_sequence(folder: Path, n: int) -> list[np.ndarray]:
    folder.mkdir(parents=True, exist_ok=True)
    frames = [smooth_panorama(ROWS, COLS, seed=i) for i in range(n)]
    for i, image in enumerate(frames):
        cv2.imwrite(str(folder / f"f_{i:03d}.png"), image)
    return frames


def rerun_check(path: Path) -> None:
    out = subprocess.run([RERUN, "mcap", "check", str(path)], capture_output=True, text=True,
                         env={"CI": "1", "PATH": "/usr/bin:/bin"}, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


# --------------------------------------------------------------------------- slow writer


def test_live_source_drops_and_counts_frames_when_the_writer_is_slow(tmp_path: Path) -> None:
    out = tmp_path / "drops.mcap"
    snapshots = []
    stats = record_camera(SyntheticCamera(rate_hz=400), out, CAM, duration_s=1.0, queue_size=4,
                          writer_delay_s=0.02, progress=snapshots.append,
                          progress_interval_s=0.2)
    assert stats.stop_reason is StopReason.DURATION and stats.finished
    assert stats.dropped_frames > stats.frames_written > 10
    assert stats.frames_captured == stats.frames_written + stats.dropped_frames
    assert len(snapshots) >= 3 and snapshots[-1] == stats
    assert [s.frames_written for s in snapshots] == sorted(s.frames_written for s in snapshots)
    replay = Replay(out)
    frames = list(replay)
    assert len(frames) == stats.frames_written
    scanner = LogScanner(out)
    list(scanner.messages())
    assert scanner.metadata[RECORDING_METADATA]["dropped_frames"] == str(stats.dropped_frames)
    assert scanner.metadata[RECORDING_METADATA]["live"] == "true"


def test_file_source_waits_for_the_writer_unless_told_to_drop(tmp_path: Path) -> None:
    smooth_sequence(tmp_path / "seq", 20)
    pattern = str(tmp_path / "seq" / "*.png")
    waited = record_camera(OpenCVDriver(pattern, grey=True), tmp_path / "wait.mcap", CAM,
                           queue_size=2, writer_delay_s=0.01)
    assert waited.dropped_frames == 0 and waited.frames_written == 20
    dropped = record_camera(OpenCVDriver(pattern, grey=True), tmp_path / "drop.mcap", CAM,
                            queue_size=2, writer_delay_s=0.01, drop_when_full=True)
    assert dropped.dropped_frames > 0
    assert dropped.frames_written + dropped.dropped_frames == 20
    assert len(list(Replay(tmp_path / "drop.mcap"))) == dropped.frames_written


# --------------------------------------------------------------------------- source faults


def test_camera_lost_stops_cleanly_and_keeps_the_frames(tmp_path: Path) -> None:
    out = tmp_path / "lost.mcap"
    camera = SyntheticCamera(rate_hz=200, lose_after=25)
    stats = record_camera(camera, out, CAM)
    assert stats.stop_reason is StopReason.CAMERA_LOST and stats.stop_reason.failed
    assert "unplugged after 25 frames" in stats.message
    assert stats.frames_written == 25 and stats.finished and camera.closed
    frames = list(Replay(out))
    assert [int(f.image[0, 0]) for f in frames] == list(range(25))
    scanner = LogScanner(out)
    list(scanner.messages())
    assert scanner.complete
    assert scanner.metadata[RECORDING_METADATA]["stop_reason"] == "camera_lost"


def test_a_driver_failure_and_wrong_sized_frames_are_reported(tmp_path: Path) -> None:
    def boom() -> None:
        raise RuntimeError("driver bug")

    stats = record_camera(SyntheticCamera(action_after=6, action=boom), tmp_path / "bug.mcap",
                          CAM)
    assert stats.stop_reason is StopReason.SOURCE_ERROR and "driver bug" in stats.message
    assert stats.frames_written == 6 and stats.finished
    wrong = record_camera(SyntheticCamera(shape=(10, 20), lose_after=5),
                          tmp_path / "wrong.mcap", CAM, drop_when_full=False)
    assert wrong.skipped_frames == 5 and wrong.frames_written == 0


def test_sigint_finishes_the_log_and_restores_handlers(tmp_path: Path) -> None:
    before = signal.getsignal(signal.SIGINT)
    out = tmp_path / "sigint.mcap"
    camera = SyntheticCamera(rate_hz=200, action_after=10,
                             action=lambda: os.kill(os.getpid(), signal.SIGINT))
    stats = record_camera(camera, out, CAM)
    assert signal.getsignal(signal.SIGINT) is before
    assert stats.stop_reason is StopReason.SIGNAL and stats.message == "SIGINT"
    assert stats.finished and 10 <= stats.frames_written <= 40
    scanner = LogScanner(out)
    list(scanner.messages())
    assert scanner.complete and scanner.metadata[RECORDING_METADATA]["stop_reason"] == "signal"


# --------------------------------------------------------------------------- killed recorder


RECORDER_SCRIPT = textwrap.dedent("""
    import json, sys
    from appmap.image.camera import CameraModel
    from recorders.capture import record_camera
    from recorders.opencv_driver import OpenCVDriver
    cam = CameraModel.panoramic(56, 256, -30, 30)
    driver = OpenCVDriver(sys.argv[1], loop=True, fps=50, start_ns=10**18, grey=True)
    stats = record_camera(driver, sys.argv[2], cam, chunk_size=int(sys.argv[3]),
                          writer_delay_s=float(sys.argv[4]))
    print(json.dumps({"frames": stats.frames_written, "reason": stats.stop_reason.value,
                      "message": stats.message, "finished": stats.finished}))
""")


def start_recorder(tmp_path: Path, pattern: str, out: Path, chunk_size: int = 32768,
                   delay_s: float = 0.004, **popen) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), CI="1")
    return subprocess.Popen([sys.executable, "-c", RECORDER_SCRIPT, pattern, str(out),
                             str(chunk_size), str(delay_s)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def wait_for_chunks(out: Path, proc: subprocess.Popen, frames: int, timeout_s: float = 30.0
                    ) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        if out.exists() and complete_chunk_images(out) >= frames:
            return
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"the recorder did not write {frames} frames in {timeout_s} s")


def test_sigkill_keeps_every_frame_of_the_complete_chunks(tmp_path: Path) -> None:
    originals = smooth_sequence(tmp_path / "seq", 10)
    out = tmp_path / "killed.mcap"
    proc = start_recorder(tmp_path, str(tmp_path / "seq" / "f_*.png"), out)
    wait_for_chunks(out, proc, frames=40)
    time.sleep(0.07)  # while the next chunk fills (it lives in the writer's memory)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    expected = complete_chunk_images(out)
    assert expected >= 40
    replay = Replay(out)  # the appmap.camera record was written first: still there
    frames = list(replay)
    assert len(frames) == expected
    # every frame up to the last complete chunk: no gaps, right pixels
    assert [f.stamp_ns for f in frames] == [10**18 + i * 20_000_000 for i in range(expected)]
    for i in (0, 9, 10, expected - 1):
        np.testing.assert_array_equal(frames[i].image, originals[i % 10])
    recovered = tmp_path / "recovered.mcap"
    kept, _ = recover_log(out, recovered)
    assert kept >= expected
    assert len(list(Replay(recovered))) == expected
    scanner = LogScanner(recovered)
    list(scanner.messages())
    assert scanner.complete
    rerun_check(recovered)


def test_sigterm_finishes_the_file(tmp_path: Path) -> None:
    smooth_sequence(tmp_path / "seq", 10)
    out = tmp_path / "term.mcap"
    proc = start_recorder(tmp_path, str(tmp_path / "seq" / "f_*.png"), out)
    wait_for_chunks(out, proc, frames=20)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["reason"] == "signal" and result["message"] == "SIGTERM" and result["finished"]
    scanner = LogScanner(out)
    n = sum(1 for ch, *_ in scanner.messages() if ch.msgtype == IMAGE)
    assert scanner.complete and not scanner.damage.any  # footer present
    assert n == result["frames"] == len(list(Replay(out)))
    assert scanner.metadata[RECORDING_METADATA]["frames"] == str(n)
    rerun_check(out)


# --------------------------------------------------------------------------- full disk


def check_full_disk_log(out: Path, frames_written: int, originals: list[np.ndarray],
                        tmp_path: Path) -> None:
    expected = complete_chunk_images(out)
    assert 5 <= expected <= frames_written
    frames = list(Replay(out))
    assert len(frames) == expected
    for i, frame in enumerate(frames):  # the looped sequence, in order, without a gap
        np.testing.assert_array_equal(frame.image, originals[i % len(originals)])
    recovered = tmp_path / "recovered.mcap"
    recover_log(out, recovered)
    assert len(list(Replay(recovered))) == expected
    rerun_check(recovered)


@pytest.fixture
def small_tmpfs(tmp_path: Path):
    mount_point = tmp_path / "tiny"
    mount_point.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (the RLIMIT_FSIZE test covers this case)")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount_point)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


def test_disk_full_stops_cleanly_with_complete_chunks_readable(tmp_path: Path,
                                                               small_tmpfs: Path) -> None:
    originals = noise_sequence(tmp_path / "seq", 12)
    out = small_tmpfs / "full.mcap"
    stats = record_camera(OpenCVDriver(str(tmp_path / "seq" / "*.png"), loop=True, grey=True),
                          out, CAM, chunk_size=32768)
    assert stats.stop_reason is StopReason.WRITE_ERROR
    assert "errno 28" in stats.message  # ENOSPC
    assert not stats.finished and stats.frames_written >= 5
    assert stats.frames_readable == complete_chunk_images(out)
    copy = tmp_path / "full.mcap"
    copy.write_bytes(out.read_bytes())
    check_full_disk_log(copy, stats.frames_written, originals, tmp_path)


def test_file_size_limit_stops_cleanly(tmp_path: Path) -> None:
    """RLIMIT_FSIZE (EFBIG, SIGXFSZ ignored) in a subprocess: the same path as a full disk."""
    originals = noise_sequence(tmp_path / "seq", 12)
    out = tmp_path / "limited.mcap"
    limit = 600_000

    def limit_file_size() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = start_recorder(tmp_path, str(tmp_path / "seq" / "*.png"), out, delay_s=0.0,
                          preexec_fn=limit_file_size)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    assert result["reason"] == "write_error" and "errno 27" in result["message"]  # EFBIG
    assert not result["finished"]
    assert out.stat().st_size <= limit
    check_full_disk_log(out, result["frames"], originals, tmp_path)
