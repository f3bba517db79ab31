"""The ``opencv`` camera driver: frames from anything ``cv2.VideoCapture`` opens, or image files.

Sources, told apart by the text of ``source``:

- a device index (``"0"``) or a V4L2 device path (``/dev/video0``): a live camera, frames stamped
  with ``time.time_ns()`` as they arrive;
- a network stream URL (``rtsp://``, ``http://``, ``https://``, ``udp://``, ``tcp://``,
  ``rtmp://``): live, stamped on arrival like a device;
- a printf-style image-sequence pattern (``frames/img_%04d.png``), read by OpenCV;
- a glob (``frames/*.png``): the matching files read in sorted name order with ``cv2.imread``;
- any other path: a video file.

Files are stamped from the stream position: ``start_ns`` (default: the time the source is
opened) plus ``CAP_PROP_POS_MSEC``, or plus ``index / fps`` when ``fps`` is given, for a glob, or
when the container's positions do not increase. Frames are returned RGB (``BGR -> RGB``) or
grey, uint8.
"""

from __future__ import annotations

import enum
import glob as globmod
import logging
import re
import time
from pathlib import Path

import cv2
import numpy as np

from recorders.errors import CameraLost, RecorderError

__all__ = ["OpenCVDriver", "SourceKind", "classify_source"]

log = logging.getLogger(__name__)

_STREAM_SCHEMES = ("rtsp", "rtsps", "http", "https", "udp", "tcp", "rtmp", "rtp", "srt")
_PRINTF = re.compile(r"%0?\d*d")
DEFAULT_FPS = 10.0


class SourceKind(enum.Enum):
    DEVICE = "device"
    STREAM = "stream"
    SEQUENCE = "sequence"  # printf pattern, read by OpenCV
    GLOB = "glob"          # files read with cv2.imread in sorted order
    FILE = "file"          # a video file

    @property
    def live(self) -> bool:
        return self in (SourceKind.DEVICE, SourceKind.STREAM)


def classify_source(source: str) -> SourceKind:
    """Which kind of source the text ``source`` names (see the module docstring)."""
    text = source.strip()
    if text.isdigit() or re.fullmatch(r"/dev/video\d+", text):
        return SourceKind.DEVICE
    scheme, sep, _ = text.partition("://")
    if sep and scheme.lower() in _STREAM_SCHEMES:
        return SourceKind.STREAM
    if any(ch in text for ch in "*?["):
        return SourceKind.GLOB
    if _PRINTF.search(text):
        return SourceKind.SEQUENCE
    return SourceKind.FILE


def _to_rgb(image: np.ndarray, grey: bool) -> np.ndarray:
    """OpenCV's BGR / BGRA / grey, uint8 or uint16 -> RGB or grey (uint16 only for grey)."""
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        if image.dtype != np.uint8:
            image = (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else \
                cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
        if grey:
            code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(image, code)
    if image.dtype not in (np.uint8, np.uint16):
        image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


class OpenCVDriver:
    """Frames from a camera device, a network stream, a video file or image files.

    Parameters
    ----------
    source : str
        Device index or ``/dev/videoN``, stream URL, printf pattern, glob, or video file.
    fps : float, optional
        Frame rate used to stamp file frames (``start_ns + index / fps``). Default: the
        container's positions (``CAP_PROP_POS_MSEC``); 10 Hz for a glob. For a device, the
        rate requested from the camera (``CAP_PROP_FPS``).
    start_ns : int, optional
        Stamp of the first file frame, ns since the Unix epoch; default: the time of
        :meth:`open`. Ignored for live sources.
    loop : bool
        Start a file source again at its end (stamps keep increasing); for tests and demos.
    grey : bool
        Return (H, W) grey frames instead of (H, W, 3) RGB.
    width, height : int, optional
        Frame size requested from a device (``CAP_PROP_FRAME_WIDTH/HEIGHT``).
    lost_after_s : float
        A live source that delivers no frame for this long raises
        :class:`~recorders.errors.CameraLost`.
    api_preference : int
        OpenCV backend (``cv2.CAP_ANY``, ``cv2.CAP_V4L2``, ``cv2.CAP_FFMPEG``, ...).
    """

    def __init__(self, source: str, *, fps: float | None = None, start_ns: int | None = None,
                 loop: bool = False, grey: bool = False, width: int | None = None,
                 height: int | None = None, lost_after_s: float = 2.0,
                 api_preference: int = cv2.CAP_ANY) -> None:
        self.source = str(source)
        self.kind = classify_source(self.source)
        self.live = self.kind.live
        self.description = f"opencv:{self.source}"
        if fps is not None and not fps > 0:
            raise RecorderError(f"fps must be positive, got {fps}")
        self.fps = fps
        self.start_ns = start_ns
        self.loop = loop and not self.live
        self.grey = grey
        self.width, self.height = width, height
        self.lost_after_s = lost_after_s
        self.api_preference = api_preference
        self.frames_read = 0
        self.unreadable_files = 0
        self._cap: cv2.VideoCapture | None = None
        self._files: list[Path] = []
        self._opened = False
        self._index = 0            # frame index within the current pass
        self._pass_offset_ns = 0   # added to stamps after each loop pass
        self._last_stamp = -1
        self._period_ns = 0
        self._use_index = False
        self._last_good = 0.0
        self._file_cursor = 0

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        if self._opened:
            return
        if self.start_ns is None:
            self.start_ns = time.time_ns()
        if self.kind is SourceKind.GLOB:
            self._files = sorted(Path(p) for p in globmod.glob(self.source)
                                 if Path(p).is_file())
            if not self._files:
                raise RecorderError(f"no files match {self.source}")
            self._period_ns = round(1e9 / (self.fps or DEFAULT_FPS))
            self._use_index = True
        else:
            self._cap = self._open_capture()
            rate = self._cap.get(cv2.CAP_PROP_FPS)
            self._period_ns = round(1e9 / (self.fps or (rate if rate > 0 else DEFAULT_FPS)))
            self._use_index = self.fps is not None
        self._opened = True
        self._last_good = time.monotonic()
        log.info("opened %s (%s)", self.source, self.kind.value)

    def _open_capture(self) -> cv2.VideoCapture:
        text = self.source.strip()
        if self.kind is SourceKind.FILE and not Path(text).exists():
            raise RecorderError(f"no such video file: {text}")
        if self.kind is SourceKind.SEQUENCE and not Path(text).parent.exists():
            raise RecorderError(f"no such folder for the image sequence {text}")
        api = self.api_preference
        if self.kind is SourceKind.DEVICE:
            target: int | str = int(text) if text.isdigit() else text
            if isinstance(target, str) and api == cv2.CAP_ANY:
                api = cv2.CAP_V4L2
        else:
            target = text
        cap = cv2.VideoCapture(target, api)
        if not cap.isOpened():
            cap.release()
            hint = {
                SourceKind.DEVICE: "is the camera connected and free? (ls /dev/video*)",
                SourceKind.STREAM: "is the URL reachable and the stream running?",
                SourceKind.SEQUENCE: "do files match the pattern (numbering starting at 0-4)?",
                SourceKind.FILE: "is it a video OpenCV's FFmpeg can decode?",
            }[self.kind]
            raise RecorderError(f"OpenCV cannot open {self.kind.value} {text}: {hint}")
        if self.kind is SourceKind.DEVICE:
            if self.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            if self.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            if self.fps:
                cap.set(cv2.CAP_PROP_FPS, self.fps)
        return cap

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._opened = False

    def __enter__(self) -> OpenCVDriver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ reading
    def read(self) -> tuple[int, np.ndarray] | None:
        """Next ``(stamp_ns, image)``; None at the end of a file source.

        Raises
        ------
        CameraLost
            A device or stream delivered no frame for ``lost_after_s`` seconds.
        """
        if not self._opened:
            self.open()
        if self.kind is SourceKind.GLOB:
            return self._read_glob()
        if self.live:
            return self._read_live()
        return self._read_file()

    def _stamp_file(self, pos_msec: float | None) -> int:
        if self._use_index or pos_msec is None:
            stamp = self.start_ns + self._pass_offset_ns + self._index * self._period_ns
        else:
            stamp = self.start_ns + self._pass_offset_ns + round(pos_msec * 1e6)
            if stamp <= self._last_stamp:
                # the container's positions do not increase: stamp by index from here on
                log.info("%s: stream positions do not increase; stamping by frame index",
                         self.source)
                self._use_index = True
                stamp = max(self._last_stamp + 1, self.start_ns + self._pass_offset_ns
                            + self._index * self._period_ns)
        self._last_stamp = stamp
        self._index += 1
        self.frames_read += 1
        return stamp

    def _next_pass(self) -> bool:
        """Restart a looped file source; False when it should end."""
        if not self.loop or self._index == 0:
            return False
        self._pass_offset_ns = self._last_stamp + self._period_ns - self.start_ns
        self._index = 0
        if self._cap is not None:
            self._cap.release()
            self._cap = self._open_capture()
        return True

    def _read_file(self) -> tuple[int, np.ndarray] | None:
        assert self._cap is not None
        ok, frame = self._cap.read()
        if not ok or frame is None:
            if not self._next_pass():
                return None
            ok, frame = self._cap.read()
            if not ok or frame is None:
                return None
        pos = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        return self._stamp_file(pos if pos >= 0 else None), _to_rgb(frame, self.grey)

    def _read_glob(self) -> tuple[int, np.ndarray] | None:
        while True:
            if self._file_cursor >= len(self._files):
                if not self._next_pass():
                    return None
                self._file_cursor = 0
            path = self._files[self._file_cursor]
            self._file_cursor += 1
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                self.unreadable_files += 1
                log.warning("skipping unreadable image file %s", path)
                continue
            return self._stamp_file(None), _to_rgb(image, self.grey)

    def _read_live(self) -> tuple[int, np.ndarray] | None:
        assert self._cap is not None
        while True:
            ok, frame = self._cap.read()
            now = time.monotonic()
            if ok and frame is not None:
                self._last_good = now
                stamp = max(time.time_ns(), self._last_stamp + 1)
                self._last_stamp = stamp
                self.frames_read += 1
                return stamp, _to_rgb(frame, self.grey)
            if self.kind is SourceKind.STREAM:
                total = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
                if total > 0 and self.frames_read >= total:
                    return None  # a finite stream (a file served over HTTP) has ended
            if now - self._last_good > self.lost_after_s:
                raise CameraLost(f"{self.kind.value} {self.source} delivered no frame for "
                                 f"{self.lost_after_s:g} s (after {self.frames_read} frames)")
            time.sleep(0.01)

    @property
    def frame_shape(self) -> tuple[int, int] | None:
        """(height, width) the source reports once open, or None when it does not say."""
        if self.kind is SourceKind.GLOB and self._files:
            image = cv2.imread(str(self._files[0]), cv2.IMREAD_UNCHANGED)
            return None if image is None else image.shape[:2]
        if self._cap is None:
            return None
        w = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        return (h, w) if w > 0 and h > 0 else None
