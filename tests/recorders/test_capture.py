"""Camera recorders: the OpenCV driver on real files, entry points, equirect geometry, CSV
odometry, mirror finding; logs read back with Replay, rosbags and Rerun."""

from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from appmap.image.camera import CameraModel, Projection, load_camera_file
from appmap.log.scan import LogScanner
from appmap.records import Pose2D
from appmap.log.replay import Replay
from recorders.capture import RECORDING_METADATA, StopReason, record_camera
from recorders.drivers import (
    FrameSource, OdometrySource, driver_names, load_driver, load_odometry, open_odometry,
)
from recorders.equirect import EquirectConverter
from recorders.errors import RecorderError
from recorders.mirror import find_mirror, format_camera_toml
from recorders.odometry import CsvOdometry, NoOdometry
from recorders.opencv_driver import OpenCVDriver, SourceKind, classify_source
from appmap.viz.viewer import rerun_binary
from tests.synthetic import smooth_panorama

RERUN = rerun_binary()
ROWS, COLS = 48, 128
CAM = CameraModel.panoramic(ROWS, COLS, -30, 30)


def colour_frame(i: int) -> np.ndarray:
    """An RGB panorama whose red channel differs from its blue one (catches BGR mix-ups)."""
    grey = smooth_panorama(ROWS, COLS, seed=i)
    return np.dstack([grey, np.full_like(grey, 20 + 10 * i), 255 - grey])


def make_video(path: Path, n: int, fps: float = 20.0) -> list[np.ndarray]:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (COLS, ROWS))
    assert writer.isOpened(), "MJPG .avi writing is not available in this OpenCV"
    frames = [colour_frame(i) for i in range(n)]
    for rgb in frames:
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return frames


def make_sequence(folder: Path, n: int) -> list[np.ndarray]:
    folder.mkdir(parents=True, exist_ok=True)
    frames = [colour_frame(i) for i in range(n)]
    for i, rgb in enumerate(frames):
        assert cv2.imwrite(str(folder / f"img_{i:04d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return frames


# --------------------------------------------------------------------------- drivers


def test_entry_points_find_the_drivers() -> None:
    assert load_driver("opencv") is OpenCVDriver
    assert load_odometry("csv") is CsvOdometry
    assert load_odometry("none") is NoOdometry
    assert "opencv" in driver_names()
    with pytest.raises(RecorderError, match=r"unknown camera driver 'nosuch'; available: .*opencv"):
        load_driver("nosuch")
    with pytest.raises(RecorderError, match=r"available: csv, none"):
        load_odometry("gps")
    assert isinstance(open_odometry("none"), NoOdometry)
    assert isinstance(OpenCVDriver("x.avi"), FrameSource)
    assert isinstance(NoOdometry(), OdometrySource)


def test_source_classification() -> None:
    assert classify_source("0") is SourceKind.DEVICE
    assert classify_source("/dev/video2") is SourceKind.DEVICE
    assert classify_source("rtsp://cam.local/stream") is SourceKind.STREAM
    assert classify_source("http://10.0.0.2:8080/video") is SourceKind.STREAM
    assert classify_source("frames/img_%04d.png") is SourceKind.SEQUENCE
    assert classify_source("frames/*.png") is SourceKind.GLOB
    assert classify_source("run.mp4") is SourceKind.FILE
    assert OpenCVDriver("0").live and not OpenCVDriver("run.mp4").live


def test_missing_sources_fail_clearly(tmp_path: Path) -> None:
    with pytest.raises(RecorderError, match="no such video file"):
        OpenCVDriver(str(tmp_path / "none.avi")).open()
    with pytest.raises(RecorderError, match="no files match"):
        OpenCVDriver(str(tmp_path / "*.png")).open()
    with pytest.raises(RecorderError, match="no such folder"):
        OpenCVDriver(str(tmp_path / "nope" / "img_%04d.png")).open()


def test_video_file_records_and_reads_back(tmp_path: Path) -> None:
    video = tmp_path / "run.avi"
    originals = make_video(video, 15, fps=20.0)
    out = tmp_path / "video.mcap"
    start = 1_700_000_000_000_000_000
    stats = record_camera(OpenCVDriver(str(video), start_ns=start), out, CAM)
    assert stats.stop_reason is StopReason.END_OF_SOURCE and stats.finished
    assert stats.frames_written == 15 and stats.dropped_frames == 0
    replay = Replay(out)
    frames = list(replay)
    assert len(frames) == 15
    assert all(f.image.shape == (ROWS, COLS, 3) for f in frames)
    # stamps from the stream position: 50 ms apart from start_ns
    assert [f.stamp_ns - start for f in frames] == [i * 50_000_000 for i in range(15)]
    # colours survive (MJPG is lossy): RGB order, not BGR
    for f, rgb in zip(frames, originals):
        assert np.abs(f.image.astype(int) - rgb).mean() < 6
    meta = LogScanner(out)
    list(meta.messages())
    rec = meta.metadata[RECORDING_METADATA]
    assert rec["frames"] == "15" and rec["stop_reason"] == "end_of_source"
    assert rec["source"] == f"opencv:{video}"


@pytest.mark.parametrize("kind", ["printf", "glob"])
def test_image_sequence_records_exact_frames(tmp_path: Path, kind: str) -> None:
    originals = make_sequence(tmp_path / "frames", 8)
    pattern = str(tmp_path / "frames" / ("img_%04d.png" if kind == "printf" else "*.png"))
    out = tmp_path / f"{kind}.mcap"
    stats = record_camera(OpenCVDriver(pattern, fps=5.0, start_ns=10**18), out, CAM)
    assert stats.frames_written == 8
    frames = list(Replay(out))
    assert len(frames) == 8
    for f, rgb in zip(frames, originals):
        np.testing.assert_array_equal(f.image, rgb)  # PNG: lossless, BGR -> RGB
    assert [f.stamp_ns for f in frames] == [10**18 + i * 200_000_000 for i in range(8)]


def test_grey_option_and_frame_limit_and_loop(tmp_path: Path) -> None:
    make_sequence(tmp_path / "frames", 4)
    out = tmp_path / "grey.mcap"
    grey_cam = CameraModel.panoramic(ROWS, COLS, -30, 30)
    stats = record_camera(OpenCVDriver(str(tmp_path / "frames" / "*.png"), grey=True, loop=True),
                          out, grey_cam, frames=10)
    assert stats.stop_reason is StopReason.FRAMES and stats.frames_written == 10
    frames = list(Replay(out))
    assert len(frames) == 10 and frames[0].image.ndim == 2
    stamps = np.array([f.stamp_ns for f in frames])
    assert (np.diff(stamps) == 100_000_000).all()  # looping keeps the 10 Hz spacing


def test_http_stream_is_live(tmp_path: Path) -> None:
    """A video served over HTTP goes through VideoCapture's network path (live stamps)."""
    import functools
    import http.server
    import threading
    make_video(tmp_path / "served.avi", 6)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))

    class Quiet(handler.func):  # type: ignore[name-defined]
        def log_message(self, *args: object) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                             functools.partial(Quiet, directory=str(tmp_path)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/served.avi"
        driver = OpenCVDriver(url)
        assert driver.live
        stats = record_camera(driver, tmp_path / "http.mcap", CAM, drop_when_full=False)
    finally:
        server.shutdown()
    assert stats.frames_written == 6
    assert stats.stop_reason in (StopReason.END_OF_SOURCE, StopReason.CAMERA_LOST)
    assert len(list(Replay(tmp_path / "http.mcap"))) == 6


# --------------------------------------------------------------------------- other tools


@pytest.fixture
def sequence_log(tmp_path: Path) -> Path:
    make_sequence(tmp_path / "frames", 6)
    out = tmp_path / "seq.mcap"
    record_camera(OpenCVDriver(str(tmp_path / "frames" / "*.png")), out, CAM)
    return out


def test_log_reads_whole_with_rosbags(sequence_log: Path) -> None:
    from rosbags.highlevel import AnyReader
    with AnyReader([sequence_log]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {"/camera/omni/image_raw": "sensor_msgs/msg/Image"}
        msgs = [reader.deserialize(raw, c.msgtype)
                for c, _, raw in reader.messages(connections=reader.connections)]
    assert len(msgs) == 6
    assert {(m.height, m.width, m.encoding) for m in msgs} == {(ROWS, COLS, "rgb8")}


def test_rerun_checks_and_converts_frames(sequence_log: Path, tmp_path: Path) -> None:
    env = {"CI": "1", "PATH": "/usr/bin:/bin"}
    check = subprocess.run([RERUN, "mcap", "check", str(sequence_log)], capture_output=True,
                           text=True, env=env, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr
    assert re.search(r"ok\s+\d+\s+\d+\s+/camera/omni/image_raw", check.stdout)
    rrd = tmp_path / "seq.rrd"
    conv = subprocess.run([RERUN, "mcap", "convert", str(sequence_log), "-o", str(rrd)],
                          capture_output=True, text=True, env=env, timeout=60)
    assert conv.returncode == 0 and rrd.stat().st_size > 0, conv.stderr
    verify = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True,
                            text=True, env=env, timeout=60)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    printed = subprocess.run([RERUN, "rrd", "print", str(rrd)], capture_output=True, text=True,
                             env=env, timeout=60)
    image_chunks = [line for line in printed.stdout.splitlines()
                    if "/camera/omni/image_raw" in line and "Image:buffer" in line]
    rows = sum(int(re.search(r"with (\d+) rows", line).group(1)) for line in image_chunks)
    assert rows == 6, printed.stdout


# --------------------------------------------------------------------------- equirect


def _equirect_code(width: int, height: int) -> np.ndarray:
    """Float image encoding (cos lon, sin lon, lat_deg) at each pixel centre."""
    u = np.arange(width)
    v = np.arange(height)
    lon = np.radians(-180.0 + (u + 0.5) * 360.0 / width)
    lat = 90.0 - (v + 0.5) * 180.0 / height
    img = np.zeros((height, width, 3), np.float32)
    img[:, :, 0] = np.cos(lon)[None, :]
    img[:, :, 1] = np.sin(lon)[None, :]
    img[:, :, 2] = lat[:, None]
    return img


@pytest.mark.parametrize("size", [(512, 256), (2048, 1024)])
def test_equirect_geometry(size: tuple[int, int]) -> None:
    width, height = size
    conv = EquirectConverter(width, height, 40, 128, -25.0, 35.0)
    pano = conv(_equirect_code(width, height))
    assert pano.shape == (40, 128, 3)
    lon = np.degrees(np.arctan2(pano[:, :, 1], pano[:, :, 0]))
    # column c looks at azimuth c*360/cols counter-clockwise: longitude -azimuth
    azimuth = np.arange(128) * 360.0 / 128
    err = (lon + azimuth[None, :] + 180.0) % 360.0 - 180.0
    assert np.abs(err).max() < 0.2
    elevation = 35.0 - np.arange(40) / 39 * 60.0
    assert np.abs(pano[:, :, 2] - elevation[:, None]).max() < 0.2
    assert conv.camera.projection is Projection.PANORAMIC
    assert conv.camera.image_shape == (40, 128)


def test_equirect_forward_and_left_on_a_real_frame(tmp_path: Path) -> None:
    """Marks at the centre column (forward) and at a quarter of the width (longitude -90:
    the robot's left) land on columns 0 and cols/4 of the recorded panorama."""
    width, height = 720, 360
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[:, width // 2 - 2: width // 2 + 2, 0] = 255        # forward: red
    rgb[:, width // 4 - 2: width // 4 + 2, 1] = 255        # lon -90 (left): green
    rgb[:, 3 * width // 4 - 2: 3 * width // 4 + 2, 2] = 255  # lon +90 (right): blue
    cv2.imwrite(str(tmp_path / "eq_0000.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    conv = EquirectConverter(width, height, 30, 64, -30, 30)
    out = tmp_path / "eq.mcap"
    stats = record_camera(OpenCVDriver(str(tmp_path / "eq_*.png")), out, None, equirect=conv)
    assert stats.frames_written == 1
    (frame,) = list(Replay(out))
    assert frame.image.shape == (30, 64, 3)
    row = frame.image[15].astype(int)
    assert int(np.argmax(row[:, 0])) in (0, 63)
    assert int(np.argmax(row[:, 1])) == 16
    assert int(np.argmax(row[:, 2])) == 48


# --------------------------------------------------------------------------- odometry


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_csv_odometry_interpolates_and_respects_tolerance(tmp_path: Path) -> None:
    odo = CsvOdometry(write_csv(tmp_path / "o.csv", "time,x,y,yaw\n# comment\n"
                                "10.0,0,0,3.0\n10.5,1,2,-3.0\n\n11.0,2,2,-3.0\n"),
                      tolerance_s=0.3)
    mid = odo.pose_at(10_250_000_000)
    assert mid.x == pytest.approx(0.5) and mid.y == pytest.approx(1.0)
    # yaw interpolates along the short arc through +-pi
    assert abs(math.remainder(mid.yaw_rad - math.pi, 2 * math.pi)) < 1e-9
    assert odo.pose_at(11_200_000_000).x == pytest.approx(2.0)   # nearest within tolerance
    assert odo.pose_at(11_400_000_000) is None                   # beyond tolerance
    assert odo.pose_at(9_000_000_000) is None


def test_csv_odometry_times_in_seconds_are_exact(tmp_path: Path) -> None:
    """A sample at 1700000000.123456789 s is found at exactly that stamp (a float of seconds
    is 238 ns coarse there): with no tolerance, the pose at its stamp is its own."""
    odo = CsvOdometry(write_csv(tmp_path / "o.csv", "time,x,y,yaw\n"
                                "1700000000.123456789,1,2,0\n1700000000.323456789,3,2,0\n"),
                      tolerance_s=0.0, max_gap_s=0.0)
    assert odo.span_ns == (1700000000123456789, 1700000000323456789)
    assert odo.pose_at(1700000000123456789) == Pose2D(1.0, 2.0, 0.0)
    assert odo.pose_at(1700000000123456790) is None


def test_csv_odometry_time_ns_and_relative(tmp_path: Path) -> None:
    odo = CsvOdometry(write_csv(tmp_path / "o.csv", "time_ns,x,y,yaw,extra\n0,0,0,0,a\n"
                                "1000000000,1,0,0.5,b\n"), relative=True)
    odo.start(5_000_000_000)
    assert odo.pose_at(5_500_000_000) == Pose2D(0.5, 0.0, 0.25)


@pytest.mark.parametrize("text, match", [
    ("time,x,y\n0,1,2\n", r"lacks \['yaw'\]"),
    ("time,x,y,yaw\n0,0,0,0\n1,zero,0,0\n", r"o\.csv:3: bad odometry row"),
    ("time,x,y,yaw\n0,0,0\n", r"o\.csv:2: .*3 fields"),
    ("time,x,y,yaw\nnan,0,0,0\n", r"o\.csv:2: .*not finite"),
    ("", "empty"),
])
def test_csv_odometry_bad_rows_name_the_line(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(RecorderError, match=match):
        CsvOdometry(write_csv(tmp_path / "o.csv", text))


def test_capture_writes_odometry_at_frame_stamps(tmp_path: Path) -> None:
    make_sequence(tmp_path / "frames", 5)
    start = 2_000_000_000_000_000_000
    lines = ["time,x,y,yaw"] + [f"{start / 1e9 + 0.05 * k:.3f},{0.01 * k},0,0" for k in range(30)]
    csv_path = write_csv(tmp_path / "odom.csv", "\n".join(lines) + "\n")
    out = tmp_path / "odom.mcap"
    stats = record_camera(OpenCVDriver(str(tmp_path / "frames" / "*.png"), start_ns=start),
                          out, CAM, odometry=open_odometry(f"csv:{csv_path}"))
    assert stats.odometry_written == 5
    frames = list(Replay(out))
    # frames every 100 ms; odometry x grows 0.2 m/s
    assert [round(f.odom.x, 6) for f in frames] == [0.0, 0.02, 0.04, 0.06, 0.08]


# --------------------------------------------------------------------------- mirror


def donut(width: int, height: int, cx: float, cy: float, r_in: float, r_out: float,
          seed: int = 0) -> np.ndarray:
    """A catadioptric-like RGB frame: a textured bright ring on a dark surround, dark hole."""
    rng = np.random.default_rng(seed)
    img = np.full((height, width), 15.0, np.float32) + rng.normal(0, 3, (height, width))
    tex = rng.uniform(60, 230, (height // 8 + 1, width // 8 + 1)).astype(np.float32)
    tex = cv2.resize(tex, (width, height), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:height, 0:width]
    tex += 30 * np.sin(12 * np.arctan2(yy - cy, xx - cx))
    s = 16  # cv2.circle with 4 fractional bits: sub-pixel centre and radius
    ring = np.zeros((height, width), np.uint8)
    cv2.circle(ring, (round(cx * s), round(cy * s)), round(r_out * s), 255, -1, cv2.LINE_AA, 4)
    cv2.circle(ring, (round(cx * s), round(cy * s)), round(r_in * s), 0, -1, cv2.LINE_AA, 4)
    hole = np.zeros((height, width), np.uint8)
    cv2.circle(hole, (round(cx * s), round(cy * s)), round(r_in * s), 255, -1, cv2.LINE_AA, 4)
    m, h = ring / 255.0, hole / 255.0
    grey = np.clip(img * (1 - m - h) + tex * m + 25 * h, 0, 255).astype(np.uint8)
    return np.dstack([grey, grey, (grey * 0.9).astype(np.uint8)])


@pytest.mark.parametrize("geometry", [
    (640, 480, 321.3, 238.7, 40.0, 200.0),
    (800, 600, 410.5, 290.2, 70.0, 280.0),
    (640, 480, 330.0, 240.0, 60.0, 260.0),   # mirror cut by the top and bottom edges
])
def test_find_mirror_on_a_synthetic_donut(geometry: tuple, tmp_path: Path) -> None:
    width, height, cx, cy, r_in, r_out = geometry
    found = find_mirror(donut(width, height, cx, cy, r_in, r_out))
    assert (found["width"], found["height"]) == (width, height)
    assert abs(found["center_x"] - cx) < 2 and abs(found["center_y"] - cy) < 2
    assert abs(found["radius_outer"] - r_out) < 2
    assert abs(found["radius_inner"] - r_in) < 2
    toml = format_camera_toml(found, -20.0, 35.0)
    (tmp_path / "cam.toml").write_text(toml)
    cam = load_camera_file(tmp_path / "cam.toml")
    assert cam.projection is Projection.CATADIOPTRIC
    assert cam.center_x == pytest.approx(found["center_x"])
    assert (cam.elevation_min_deg, cam.elevation_max_deg) == (-20.0, 35.0)


def test_find_mirror_refuses_a_blank_frame() -> None:
    with pytest.raises(RecorderError, match="no mirror found"):
        find_mirror(np.full((240, 320), 10, np.uint8))


# --------------------------------------------------------------------------- compressed frames


def test_compressed_frames(tmp_path: Path) -> None:
    originals = make_sequence(tmp_path / "frames", 4)
    pattern = str(tmp_path / "frames" / "*.png")
    png = record_camera(OpenCVDriver(pattern), tmp_path / "png.mcap", CAM, compressed="png")
    assert png.frames_written == 4
    replay = Replay(tmp_path / "png.mcap")
    assert replay.image_channel.topic == "/camera/omni/image_raw/compressed"
    for f, rgb in zip(replay, originals):
        np.testing.assert_array_equal(f.image, rgb)
    record_camera(OpenCVDriver(pattern), tmp_path / "jpg.mcap", CAM, compressed="jpg")
    frames = list(Replay(tmp_path / "jpg.mcap"))
    assert len(frames) == 4 and np.abs(frames[0].image.astype(int) - originals[0]).mean() < 6
    with pytest.raises(RecorderError, match="not jpeg or png"):
        record_camera(OpenCVDriver(pattern), tmp_path / "x.mcap", CAM, compressed="webp")
    env = {"CI": "1", "PATH": "/usr/bin:/bin"}
    rrd = tmp_path / "jpg.rrd"
    subprocess.run([RERUN, "mcap", "convert", str(tmp_path / "jpg.mcap"), "-o", str(rrd)],
                   check=True, capture_output=True, env=env, timeout=60)
    printed = subprocess.run([RERUN, "rrd", "print", str(rrd)], capture_output=True,
                             text=True, env=env, timeout=60).stdout
    assert re.search(r"with 4 rows .* /camera/omni/image_raw/compressed .*EncodedImage:blob",
                     printed), printed


def test_a_failing_progress_callback_still_finishes_the_log(tmp_path: Path) -> None:
    make_sequence(tmp_path / "frames", 3)

    def progress(stats) -> None:
        raise ValueError("display gone")

    out = tmp_path / "p.mcap"
    with pytest.raises(ValueError, match="display gone"):
        record_camera(OpenCVDriver(str(tmp_path / "frames" / "*.png"), loop=True), out, CAM,
                      progress=progress, progress_interval_s=0.01)
    scanner = LogScanner(out)
    list(scanner.messages())
    assert scanner.complete
    assert scanner.metadata[RECORDING_METADATA]["stop_reason"] == "source_error"
