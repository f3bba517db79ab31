"""Record a camera (and odometry) into a ROS 2 MCAP log: capture and writing on two threads.

Three threads share the work:

- the *capture* thread reads the :class:`~recorders.drivers.FrameSource` and puts frames on a
  bounded queue. For a live source it never waits for the disk: when the queue is full the
  frame is dropped and counted. For a file source (nothing is lost by waiting) it waits for
  room instead.
- the *writer* thread takes frames off the queue, converts them (equirectangular to panorama,
  JPEG/PNG), writes them with :class:`appmap.log.writer.LogWriter` (each message flushed, so a
  killed recorder leaves every complete chunk readable) and writes the odometry pose at each
  frame's stamp.
- the calling (main) thread installs SIGINT/SIGTERM handlers that only set a stop flag, calls
  the ``progress`` callback about twice a second, and at the end writes the ``appmap.recording``
  metadata record and the summary. A second signal discards the frames still queued.

The ``appmap.camera`` record is written before the first frame, so a killed log still has it.
Recording stops on ``frames`` / ``duration_s``, at the end of a file source, on a signal, when
a live source is lost (:class:`~recorders.errors.CameraLost`) or when writing fails (disk
full): each is reported in :class:`CaptureStats` and in the ``appmap.recording`` record.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from appmap.image.camera import METADATA_NAME, CameraModel
from appmap.errors import AppmapError
from appmap.image.codec import FrameDecodeError, encode_compressed
from appmap.log.writer import LogWriter
from recorders.drivers import FrameSource, OdometrySource
from recorders.equirect import EquirectConverter
from recorders.errors import CameraLost, RecorderError

__all__ = ["StopReason", "CaptureStats", "record_camera", "format_progress",
           "RECORDING_METADATA"]

log = logging.getLogger(__name__)

RECORDING_METADATA = "appmap.recording"
_SENTINEL = None


class StopReason(enum.Enum):
    """Why a recording ended."""

    FRAMES = "frames"                  # the requested number of frames was recorded
    DURATION = "duration"              # the requested duration elapsed
    END_OF_SOURCE = "end_of_source"    # a file source (or finite stream) ended
    SIGNAL = "signal"                  # SIGINT (Ctrl-C) or SIGTERM
    CAMERA_LOST = "camera_lost"        # a live source disappeared
    SOURCE_ERROR = "source_error"      # the driver failed in another way
    WRITE_ERROR = "write_error"        # the log could not be written (disk full, ...)

    @property
    def failed(self) -> bool:
        """True for endings that are not what the user asked for."""
        return self in (StopReason.CAMERA_LOST, StopReason.SOURCE_ERROR,
                        StopReason.WRITE_ERROR)


@dataclass(frozen=True, slots=True)
class CaptureStats:
    """A snapshot of a recording (the live progress line, or the final result).

    Attributes
    ----------
    output : Path
    source : str
        The source's description.
    frames_captured : int
        Frames read from the source.
    frames_written : int
        Frames written to the log.
    dropped_frames : int
        Frames of a live source dropped because the writer's queue was full.
    skipped_frames : int
        Frames not written because they did not fit the camera model (wrong size) or could not
        be encoded.
    discarded_frames : int
        Frames still queued when a second signal asked to stop at once.
    odometry_written : int
        Odometry messages written (one per frame with a pose).
    bytes_written : int
        Size of the log file so far (bytes).
    elapsed_s : float
        Wall time since capture started (seconds).
    first_stamp_ns, last_stamp_ns : int or None
        Stamps of the first and last frame written.
    stop_reason : StopReason or None
        None while recording.
    message : str
        Detail for the stop reason (the signal's name, the error text); empty otherwise.
    finished : bool
        The log was closed with its summary and ``appmap.recording`` record (False after a
        write error: then only its complete chunks are readable).
    frames_readable : int or None
        After a write error, the frames the log still holds (those of its complete chunks;
        the frames of the chunk being written when the disk filled are lost). None otherwise.
    """

    output: Path
    source: str
    frames_captured: int = 0
    frames_written: int = 0
    dropped_frames: int = 0
    skipped_frames: int = 0
    discarded_frames: int = 0
    odometry_written: int = 0
    bytes_written: int = 0
    elapsed_s: float = 0.0
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    stop_reason: StopReason | None = None
    message: str = ""
    finished: bool = False
    frames_readable: int | None = None

    @property
    def fps(self) -> float:
        """Capture rate so far (frames read per second of wall time)."""
        return self.frames_captured / self.elapsed_s if self.elapsed_s > 0 else 0.0


def format_progress(stats: CaptureStats) -> str:
    """One line for a live display: ``frames 120 | 29.8 fps | dropped 0 | 12.3 MB``."""
    line = (f"frames {stats.frames_written} | {stats.fps:.1f} fps | dropped "
            f"{stats.dropped_frames} | {stats.bytes_written / 1e6:.1f} MB")
    if stats.skipped_frames:
        line += f" | skipped {stats.skipped_frames}"
    if stats.stop_reason is not None:
        line += f" | stopped: {stats.stop_reason.value}"
        if stats.message:
            line += f" ({stats.message})"
    return line


class _Stop:
    """A stop flag that remembers the first reason given."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.abort = threading.Event()
        self.reason: StopReason | None = None
        self.message = ""
        self._lock = threading.Lock()

    def set(self, reason: StopReason, message: str = "") -> None:
        with self._lock:
            if self.reason is None:
                self.reason, self.message = reason, message
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()


class _Recorder:
    """State shared by the three threads of one :func:`record_camera` call."""

    def __init__(self, source: FrameSource, writer: LogWriter, camera: CameraModel,
                 odometry: OdometrySource | None, frames: int | None, duration_s: float | None,
                 compressed: str | None, queue_size: int, drop_when_full: bool,
                 equirect: EquirectConverter | None, writer_delay_s: float) -> None:
        self.source = source
        self.writer = writer
        self.camera = camera
        self.odometry = odometry
        self.frames = frames
        self.duration_s = duration_s
        self.compressed = compressed
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.drop_when_full = drop_when_full
        self.equirect = equirect
        self.writer_delay_s = writer_delay_s
        self.stop = _Stop()
        self.t0 = time.monotonic()
        # counters: each written by one thread only
        self.captured = 0
        self.queued = 0
        self.dropped = 0
        self.written = 0
        self.skipped = 0
        self.discarded = 0
        self.odom_written = 0
        self.first_stamp: int | None = None
        self.last_stamp: int | None = None
        self.write_failed = False
        self._warned: set[str] = set()

    # ------------------------------------------------------------------ capture thread
    def capture_loop(self) -> None:
        last = -1
        try:
            while not self.stop.is_set():
                if self.duration_s is not None and time.monotonic() - self.t0 >= self.duration_s:
                    self.stop.set(StopReason.DURATION, f"{self.duration_s:g} s")
                    break
                try:
                    item = self.source.read()
                except CameraLost as exc:
                    log.warning("camera lost: %s", exc)
                    self.stop.set(StopReason.CAMERA_LOST, str(exc))
                    break
                except Exception as exc:  # noqa: BLE001 - a driver failure ends the recording
                    log.error("camera driver failed: %s: %s", type(exc).__name__, exc)
                    self.stop.set(StopReason.SOURCE_ERROR, f"{type(exc).__name__}: {exc}")
                    break
                if item is None:
                    self.stop.set(StopReason.END_OF_SOURCE)
                    break
                stamp, image = item
                stamp = int(stamp)
                if stamp <= last:  # keep stamps strictly increasing, as readers expect
                    stamp = last + 1
                last = stamp
                self.captured += 1
                if not self._enqueue((stamp, image)):
                    continue
                self.queued += 1
                if self.frames is not None and self.queued >= self.frames:
                    self.stop.set(StopReason.FRAMES, f"{self.frames} frames")
                    break
        finally:
            self.stop.set(StopReason.SOURCE_ERROR, "capture ended unexpectedly")

    def _enqueue(self, item: tuple[int, np.ndarray]) -> bool:
        if self.drop_when_full:
            try:
                self.queue.put_nowait(item)
                return True
            except queue.Full:
                self.dropped += 1
                if self.dropped == 1:
                    log.warning("writer is behind: dropping frames (queue of %d full)",
                                self.queue.maxsize)
                return False
        while not self.stop.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    # ------------------------------------------------------------------ writer thread
    def writer_loop(self) -> None:
        try:
            while True:
                item = self.queue.get()
                if item is _SENTINEL:
                    return
                if self.stop.abort.is_set() or self.write_failed:
                    self.discarded += 1
                    continue
                if self.writer_delay_s:
                    time.sleep(self.writer_delay_s)
                self._write(*item)
        except Exception as exc:  # noqa: BLE001 - keep the main thread able to finish
            log.error("log writer failed: %s: %s", type(exc).__name__, exc)
            self.write_failed = True
            self.stop.set(StopReason.WRITE_ERROR, f"{type(exc).__name__}: {exc}")
            self._drain()

    def _drain(self) -> None:
        while True:
            item = self.queue.get()
            if item is _SENTINEL:
                return
            self.discarded += 1

    def _skip(self, reason: str) -> None:
        self.skipped += 1
        if reason not in self._warned:
            self._warned.add(reason)
            log.warning("frame not written: %s", reason)

    def _write(self, stamp: int, image: np.ndarray) -> None:
        if self.equirect is not None:
            try:
                image = self.equirect(image)
            except RecorderError as exc:
                self._skip(str(exc))
                return
        expected = self.camera.image_shape
        if image.shape[:2] != expected:
            self._skip(f"frame is {image.shape[1]}x{image.shape[0]}, the camera model says "
                       f"{expected[1]}x{expected[0]}")
            return
        try:
            if self.compressed:
                data = encode_compressed(image, self.compressed)
        except FrameDecodeError as exc:
            self._skip(str(exc))
            return
        try:
            if self.compressed:
                self.writer.write_compressed_image(stamp, data, self.compressed)
            else:
                self.writer.write_image(stamp, image)
        except FrameDecodeError as exc:  # an image the raw encoder cannot store
            self._skip(str(exc))
            return
        except OSError as exc:
            self._write_error(exc)
            return
        self.written += 1
        if self.first_stamp is None:
            self.first_stamp = stamp
            if self.odometry is not None:
                self.odometry.start(stamp)
        self.last_stamp = stamp
        if self.odometry is not None:
            pose = self.odometry.pose_at(stamp)
            if pose is not None:
                try:
                    self.writer.write_odometry(stamp, pose)
                except OSError as exc:
                    self._write_error(exc)
                    return
                self.odom_written += 1

    def _write_error(self, exc: OSError) -> None:
        text = exc.strerror or str(exc)
        log.error("cannot write %s: %s; stopping (complete chunks stay readable)",
                  self.writer.path, text)
        self.write_failed = True
        self.stop.set(StopReason.WRITE_ERROR, f"errno {exc.errno}: {text}")

    # ------------------------------------------------------------------ snapshots
    def stats(self, finished: bool = False, readable: int | None = None) -> CaptureStats:
        try:
            size = self.writer.path.stat().st_size
        except OSError:
            size = 0
        return CaptureStats(
            output=self.writer.path, source=getattr(self.source, "description", repr(self.source)),
            frames_captured=self.captured, frames_written=self.written,
            dropped_frames=self.dropped, skipped_frames=self.skipped,
            discarded_frames=self.discarded, odometry_written=self.odom_written,
            bytes_written=size, elapsed_s=time.monotonic() - self.t0,
            first_stamp_ns=self.first_stamp, last_stamp_ns=self.last_stamp,
            stop_reason=self.stop.reason if self.stop.is_set() else None,
            message=self.stop.message, finished=finished, frames_readable=readable)


def _install_handlers(stop: _Stop) -> dict[int, object]:
    """SIGINT/SIGTERM set the stop flag (a second one discards queued frames)."""
    if threading.current_thread() is not threading.main_thread():
        log.debug("not on the main thread: signal handlers not installed")
        return {}

    def handler(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if stop.is_set() and stop.reason is StopReason.SIGNAL:
            log.warning("%s again: stopping now, discarding queued frames", name)
            stop.abort.set()
        else:
            log.info("%s: finishing the log (send it again to discard queued frames)", name)
            stop.set(StopReason.SIGNAL, name)

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.getsignal(sig)
        signal.signal(sig, handler)
    return previous


def _restore_handlers(previous: dict[int, object]) -> None:
    for sig, old in previous.items():
        signal.signal(sig, old if old is not None else signal.SIG_DFL)


def record_camera(source: FrameSource, output: str | Path, camera: CameraModel | None, *,
                  odometry: OdometrySource | None = None, frames: int | None = None,
                  duration_s: float | None = None, compressed: str | None = None,
                  queue_size: int = 64, progress: Callable[[CaptureStats], None] | None = None,
                  equirect: EquirectConverter | None = None,
                  drop_when_full: bool | None = None, chunk_size: int = 1 << 20,
                  progress_interval_s: float = 0.5, writer_delay_s: float = 0.0,
                  source_timeout_s: float = 5.0) -> CaptureStats:
    """Record frames from ``source`` (and poses from ``odometry``) into the MCAP log ``output``.

    Parameters
    ----------
    source : FrameSource
        Opened here (if not yet) and closed at the end.
    output : str or Path
        The ``.mcap`` file to write (replaced if it exists).
    camera : CameraModel or None
        The geometry of the frames *as written*, stored in the ``appmap.camera`` record. With
        ``equirect`` it may be None (the converter's panoramic model is used); otherwise it must
        match the converter's output.
    odometry : OdometrySource, optional
        When given, ``pose_at(stamp)`` of each written frame is written to ``/odom`` (and
        ``/tf``) at the frame's stamp.
    frames : int, optional
        Stop after this many frames were queued for writing (dropped frames do not count).
    duration_s : float, optional
        Stop after this much wall time (seconds).
    compressed : {"jpeg", "png"}, optional
        Write ``sensor_msgs/msg/CompressedImage`` instead of raw ``sensor_msgs/msg/Image``.
    queue_size : int
        Frames the queue between capture and writer holds.
    progress : callable, optional
        Called with a :class:`CaptureStats` snapshot every ``progress_interval_s`` seconds and
        once at the end (from the calling thread).
    equirect : EquirectConverter, optional
        Convert each equirectangular frame to a panorama before writing.
    drop_when_full : bool, optional
        Drop frames when the queue is full instead of waiting; default: ``source.live``.
    chunk_size : int
        MCAP chunk size (bytes, uncompressed): a kill loses at most the open chunk.
    writer_delay_s : float
        Sleep this long before writing each frame (throttles the writer; used by the tests to
        make a slow disk).
    source_timeout_s : float
        After a stop, how long to wait for a source stuck inside ``read()``.

    Returns
    -------
    CaptureStats
        The final counts, with ``stop_reason`` set and ``finished`` telling whether the log
        was closed with its summary.

    Raises
    ------
    RecorderError
        Bad arguments, or a source that cannot be opened (nothing is recorded then).
    appmap.errors.LogError
        When ``output`` cannot be created.
    """
    if compressed is not None:
        compressed = {"jpg": "jpeg"}.get(compressed.lower(), compressed.lower())
        if compressed not in ("jpeg", "png"):
            raise RecorderError(f"compressed format {compressed!r} is not jpeg or png")
    if equirect is not None:
        if camera is None:
            camera = equirect.camera
        elif camera.image_shape != equirect.camera.image_shape:
            raise RecorderError(f"camera model {camera.image_shape} differs from the "
                                f"equirectangular converter's output {equirect.camera.image_shape}")
    if camera is None:
        raise RecorderError("a camera model is needed (or an equirectangular converter)")
    if frames is not None and frames < 1:
        raise RecorderError(f"frames must be at least 1, got {frames}")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise RecorderError(f"duration must be a positive number of seconds, got {duration_s}")
    if queue_size < 1:
        raise RecorderError(f"queue size must be at least 1, got {queue_size}")

    source.open()
    try:
        writer = LogWriter(output, chunk_size=chunk_size)
    except AppmapError:
        source.close()
        raise
    try:
        writer.add_metadata(METADATA_NAME, camera.to_metadata())
    except OSError as exc:
        source.close()
        with contextlib.suppress(OSError):
            writer.close()
        raise RecorderError(f"cannot write {output}: {exc.strerror or exc}") from None
    rec = _Recorder(source, writer, camera, odometry, frames, duration_s, compressed,
                    queue_size, source.live if drop_when_full is None else drop_when_full,
                    equirect, writer_delay_s)
    previous = _install_handlers(rec.stop)
    capture = threading.Thread(target=rec.capture_loop, name="appmap-capture", daemon=True)
    writing = threading.Thread(target=rec.writer_loop, name="appmap-writer", daemon=True)
    interrupted: BaseException | None = None
    try:
        writing.start()
        capture.start()
        try:
            while not rec.stop.event.wait(progress_interval_s):
                if progress is not None:
                    progress(rec.stats())
        except BaseException as exc:  # a failing progress callback, KeyboardInterrupt, ...
            interrupted = exc
            rec.stop.set(StopReason.SIGNAL if isinstance(exc, KeyboardInterrupt)
                         else StopReason.SOURCE_ERROR, f"{type(exc).__name__}: {exc}")
        capture.join(source_timeout_s)
        if capture.is_alive():
            log.warning("the camera driver did not return within %.1f s; closing the log "
                        "without it", source_timeout_s)
        rec.queue.put(_SENTINEL)
        writing.join()
    finally:
        _restore_handlers(previous)
        try:
            source.close()
        except Exception as exc:  # noqa: BLE001 - the log matters more than the driver
            log.warning("closing the camera failed: %s", exc)
    finished = _finish(rec, camera, compressed, odometry, equirect)
    if interrupted is not None:
        raise interrupted
    readable = None if finished else _readable_frames(writer.path)
    stats = rec.stats(finished=finished, readable=readable)
    if readable is not None:
        log.warning("%s holds %d readable frame(s) in complete chunks; `appmap recover` "
                    "rewrites them as a valid log", writer.path, readable)
    if progress is not None:
        progress(stats)
    log.info("%s: %s", writer.path.name, format_progress(stats))
    return stats


def _readable_frames(path: Path) -> int:
    """Frames in the complete chunks of a log that could not be finished."""
    from appmap.log.ros import COMPRESSED_IMAGE, IMAGE
    from appmap.log.scan import LogScanner
    try:
        scanner = LogScanner(path)
        return sum(1 for channel, *_ in scanner.messages()
                   if channel.msgtype in (IMAGE, COMPRESSED_IMAGE))
    except (AppmapError, OSError):
        return 0


def _finish(rec: _Recorder, camera: CameraModel, compressed: str | None,
            odometry: OdometrySource | None, equirect: EquirectConverter | None) -> bool:
    """Write the ``appmap.recording`` record and the summary; False when that failed."""
    writer = rec.writer
    if rec.write_failed:
        # the summary cannot be written; chunks remain
        with contextlib.suppress(Exception):
            writer.close()
        return False
    reason = rec.stop.reason or StopReason.SOURCE_ERROR
    values = {
        "frames": rec.written,
        "frames_captured": rec.captured,
        "dropped_frames": rec.dropped,
        "skipped_frames": rec.skipped,
        "discarded_frames": rec.discarded,
        "odometry_messages": rec.odom_written,
        "source": getattr(rec.source, "description", repr(rec.source)),
        "live": str(bool(rec.source.live)).lower(),
        "odometry": getattr(odometry, "description", "none") if odometry else "none",
        "stop_reason": reason.value,
        "stop_detail": rec.stop.message,
        "compressed": compressed or "none",
        "equirect": "true" if equirect is not None else "false",
        "projection": camera.projection.value,
        "first_stamp_ns": rec.first_stamp if rec.first_stamp is not None else "",
        "last_stamp_ns": rec.last_stamp if rec.last_stamp is not None else "",
        "elapsed_s": f"{time.monotonic() - rec.t0:.3f}",
        "recorder": "appmap recorders.capture",
    }
    try:
        writer.add_metadata(RECORDING_METADATA, {k: str(v) for k, v in values.items()})
        writer.close()
    except OSError as exc:
        rec.stop.reason = StopReason.WRITE_ERROR
        rec.stop.message = f"errno {exc.errno}: {exc.strerror or exc}"
        log.error("cannot finish %s: %s (complete chunks stay readable)", writer.path,
                  rec.stop.message)
        with contextlib.suppress(OSError):
            writer.close()
        return False
    return True
