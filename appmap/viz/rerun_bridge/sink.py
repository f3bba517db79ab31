"""The Rerun sink: each stage's output of a replay logged into the entity tree of
:mod:`appmap.viz.rerun_bridge`, to a file, a spawned viewer, a running viewer or a server."""

from __future__ import annotations

import math
import signal
import subprocess
import time
from collections import defaultdict

import numpy as np
import rerun as rr
from rerun.chunk import McapReader

from appmap.errors import AppmapError
from appmap.viz.rerun_bridge.layout import (
    BELIEF_FLOOR,
    CAND,
    CURRENT,
    EYE_FOV_Y,
    EYE_ROTATION,
    LOG_TIME,
    MAP_EYE,
    NODE,
    POSE,
    SINGLE,
    SPRING,
    TRUTH,
    blueprint,
    eye_position,
    readable,
    strips,
    to_u8,
    xyz,
)
from appmap.viz.sinks import FrameResult, Summary
from appmap.viz.viewer import (check_listening, free_port, loopback, start_rerun,
                               stop_rerun)

__all__ = ["RerunSink"]


class _Rows:
    """Rows of one entity waiting to be sent as columns: their frame, stamp and values."""

    __slots__ = ("frames", "stamps", "values")

    def __init__(self) -> None:
        self.frames: list[int] = []
        self.stamps: list[int] = []
        self.values: list = []

    def add(self, frame: int, stamp_ns: int, value) -> None:
        self.frames.append(frame)
        self.stamps.append(stamp_ns)
        self.values.append(value)

    def indexes(self, sel: slice = slice(None)) -> list[rr.TimeColumn]:
        return [rr.TimeColumn("frame", sequence=np.asarray(self.frames[sel], dtype=np.int64)),
                rr.TimeColumn(LOG_TIME, timestamp=np.asarray(self.stamps[sel],
                                                               dtype="datetime64[ns]"))]


class RerunSink:
    """Logs every stage of a replay to Rerun: a file, a spawned viewer, a running viewer, or
    a server on 127.0.0.1.

    Per-frame entities (images, the current node, candidates, heading) and the time series
    are collected for a few frames and sent as columns (``send_columns``): one row per frame
    as with ``log``, at a fraction of the cost per row. They go out every ``flush_frames``
    frames or ``flush_s`` seconds, whichever comes first, so a live viewer lags by at most
    about that much; :meth:`finish` and :meth:`close` send the rest.

    Parameters
    ----------
    name : recording name (the log's file stem)
    rrd : write the recording to this file
    spawn : start a native viewer and stream to it
    connect : stream to a running viewer at this URL
    serve : serve the recording (gRPC and the web viewer) for a browser
    bind : the address the spawned viewer or the server listens on (127.0.0.1: this machine
        only, unless told otherwise)
    embed_log : also log the raw topics of this MCAP file (Rerun's MCAP loader)
    map_every, max_map_logs : the whole map graph (nodes and springs) of ``n`` nodes is
        logged every ``max(map_every, ceil(n / max_map_logs))`` frames (and at the end), so
        that its cost per frame stays bounded as the map grows
    flush_frames, flush_s : how often the collected per-frame rows are sent
    """

    def __init__(self, name: str, *, rrd: str | None = None, spawn: bool = False,
                 connect: str | None = None, serve: bool = False, bind: str = "127.0.0.1",
                 embed_log: str | None = None,
                 map_every: int = 4, max_map_logs: int = 100, flush_frames: int = 32,
                 flush_s: float = 0.25) -> None:
        if connect:
            check_listening(connect)  # before any work: the SDK would retry, then fail
        self.rec = rr.RecordingStream("appmap", recording_id=None)
        self.rec.send_recording_name(name)
        bp = blueprint()
        sinks = []
        self._servers: list[subprocess.Popen] = []
        self.serve_url: str | None = None
        if rrd:
            sinks.append(rr.FileSink(rrd))
        if connect:
            sinks.append(rr.GrpcSink(connect))
        if spawn:
            port = free_port(bind)
            self._servers.append(start_rerun(["--bind", bind, "--port", str(port)]))
            sinks.append(rr.GrpcSink(f"rerun+http://{loopback(bind)}:{port}/proxy"))
        if serve:
            port, web = free_port(bind), free_port(bind)
            self._servers.append(start_rerun(["--serve-web", "--bind", bind, "--port",
                                               str(port), "--web-viewer-port", str(web)]))
            grpc_url = f"rerun+http://{loopback(bind)}:{port}/proxy"
            sinks.append(rr.GrpcSink(grpc_url))
            self.serve_url = f"http://{loopback(bind)}:{web}/?url={grpc_url}"
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=bp)
        self.map_every = max(1, int(map_every))
        self.max_map_logs = max(1, int(max_map_logs))
        self.flush_frames = max(1, int(flush_frames))
        self.flush_s = float(flush_s)
        self._images: dict[str, _Rows] = defaultdict(_Rows)
        self._points: dict[str, _Rows] = defaultdict(_Rows)   # (positions, colour, radius, labels)
        # map/heading, map/pose: (origin, vector) or None
        self._arrows: dict[str, _Rows] = defaultdict(_Rows)
        self._arrow_shown: set[str] = set()            # an arrow was logged (None: clear it)
        self._eyes = _Rows()                                   # map/eye: its position
        self._series: dict[str, _Rows] = defaultdict(_Rows)
        self._pending = 0
        self._flushed_at = time.monotonic()
        self._map_logged_at = -10**9
        self._last_map = None
        self._shown: np.ndarray | None = None   # the node positions map/nodes shows now
        # the last frame's markers (current node, ranked candidates, heading arrow), drawn
        # again on the final map by finish()
        self._marks: tuple[int | None, list[tuple[int, int]], float | None] | None = None
        self._eye_static = False
        self._last_frame = -1
        self._last_stamp = 0
        # the map frame: x, y on the floor, z up (right-handed), and the Map view's eye
        self.rec.log("map", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(MAP_EYE, rr.Pinhole(fov_y=EYE_FOV_Y, aspect_ratio=1.0,
                                         camera_xyz=rr.ViewCoordinates.RDF,
                                         image_plane_distance=0.01, color=(0, 0, 0, 0),
                                         line_width=0.0), static=True)
        if embed_log:
            # Rerun's own MCAP reader, synchronously: the raw topics keep their topic names as
            # entity paths and land on the same message_log_time timeline as the stages.
            rr.send_chunks(McapReader(embed_log, recover=True).stream(), recording=self.rec)

    # -- the Sink protocol
    def camera(self, frame_shape: tuple[int, ...]) -> None:
        pass

    def reference_map(self, positions: np.ndarray, edges: np.ndarray) -> None:
        self._last_map = np.asarray(positions, dtype=np.float32).reshape(-1, 2)
        # a fixed map: the eye frames it once and for all, on every timeline
        self.rec.log(MAP_EYE, self._eye_transform(self._last_map), static=True)
        self._eye_static = True
        self.rec.set_time("frame", sequence=0)
        self._log_graph(self._last_map, np.asarray(edges, dtype=np.int64).reshape(-1, 2))

    def _time(self, index: int, stamp_ns: int) -> None:
        self.rec.set_time("frame", sequence=index)
        self.rec.set_time(LOG_TIME, timestamp=np.datetime64(int(stamp_ns), "ns"))

    def frame(self, result: FrameResult) -> None:
        frame = result.frame
        index, stamp = frame.index, int(frame.stamp_ns)
        self._last_frame, self._last_stamp = index, stamp
        images = self._images
        images["camera/raw"].add(index, stamp, to_u8(np.asarray(frame.image)))
        images["camera/panorama"].add(index, stamp, to_u8(result.panorama))
        images["camera/filtered"].add(index, stamp, to_u8(result.filtered))
        self._collect_descriptor(result, index, stamp)
        series = self._series
        for stage, seconds in result.timings_s.items():
            series[f"timing/{stage}_ms"].add(index, stamp, seconds * 1e3)
        loc = result.localization
        if loc is not None and loc.candidates:
            series["descriptor/distance/best"].add(index, stamp, loc.candidates[0].distance)
            if len(loc.candidates) > 1:
                series["descriptor/distance/second"].add(index, stamp,
                                                         loc.candidates[1].distance)
            series["descriptor/confidence"].add(index, stamp, loc.confidence)
        if result.position_error_m is not None:
            series["errors/position_m"].add(index, stamp, result.position_error_m)
        if result.heading_error_deg is not None:
            series["errors/heading_deg"].add(index, stamp, result.heading_error_deg)
        self._collect_map(result, index, stamp)
        self._pending += 1
        if (self._pending >= self.flush_frames
                or time.monotonic() - self._flushed_at >= self.flush_s):
            self._flush()

    def _collect_descriptor(self, result: FrameResult, index: int, stamp: int) -> None:
        orient = np.asarray(result.orientation)
        images = self._images
        if np.iscomplexobj(orient) and orient.ndim == 2:
            mag = np.log1p(np.abs(orient))
            images["descriptor/magnitude"].add(index, stamp,
                                               readable(to_u8(mag.astype(np.float32))))
            phase = (np.angle(orient) + math.pi) / (2 * math.pi)
            images["descriptor/phase"].add(index, stamp,
                                           readable(to_u8(phase.astype(np.float32))))
        else:
            pos = np.asarray(result.position, dtype=np.float32)
            images["descriptor/magnitude"].add(index, stamp, readable(to_u8(pos[None, :])))

    def _moved(self, positions: np.ndarray) -> bool:
        """The nodes shown have moved visibly (a loop closure, a new layout): more than 5 cm
        or 2 % of the map's size."""
        shown = self._shown
        if shown is None or not len(shown):
            return False
        n = min(len(shown), len(positions))
        moved = float(np.max(np.abs(positions[:n] - shown[:n]))) if n else 0.0
        size = float(np.max(np.ptp(shown, axis=0))) if len(shown) > 1 else 0.0
        return moved > max(0.05, 0.02 * size)

    def _at(self, nodes: list[int]) -> np.ndarray:
        """Where the map view draws ``nodes`` now: at the positions of the graph it shows
        (logged every few frames), newer nodes at their current positions; (k, 2)."""
        shown, current = self._shown, self._last_map
        out = [shown[i] if shown is not None and i < len(shown) else current[i] for i in nodes]
        return np.asarray(out, dtype=np.float32).reshape(-1, 2)

    def _collect_map(self, result: FrameResult, index: int, stamp: int) -> None:
        snap = result.map
        current = None
        if snap is not None:
            positions = np.asarray(snap.positions, dtype=np.float32).reshape(-1, 2)
            self._last_map = positions
            n = len(positions)
            if snap.energy.size:
                self._series["map/energy/final"].add(index, stamp, float(snap.energy[-1]))
                self._series["map/energy/steps"].add(index, stamp, float(snap.energy.size))
            every = max(self.map_every, math.ceil(n / self.max_map_logs))
            # the graph is logged every few frames, and at once when its nodes moved: the
            # markers below are drawn where the view shows their nodes, not off the map
            if index - self._map_logged_at >= every or self._moved(positions):
                self._map_logged_at = index
                self._time(index, stamp)
                self._log_graph(positions, np.asarray(snap.edges).reshape(-1, 2))
                if not self._eye_static:
                    self._eyes.add(index, stamp, eye_position(positions))
            if n:
                current = int(snap.new_node)
                self._points["map/current"].add(
                    index, stamp, (self._at([current]), CURRENT, 0.06, None))
        loc = result.localization
        positions = self._last_map
        ranked: list[tuple[int, int]] = []
        arrow_yaw = None
        if loc is not None and positions is not None and loc.candidates:
            kept = [c for c in loc.candidates if c.node < len(positions)]
            ranked = [(c.node, c.rank) for c in kept]
            self._points["map/candidates"].add(
                index, stamp, (self._at([c.node for c in kept]), CAND, 0.05,
                               [str(c.rank) for c in kept]))
            best = loc.candidates[0]
            yaw = result.map_heading_rad
            if yaw is not None and best.node < len(positions):
                arrow_yaw = float(yaw)
                self._arrow("map/heading", index, stamp, (self._at([best.node])[0], yaw))
            else:
                self._arrow("map/heading", index, stamp, None)
        self._marks = (current, ranked, arrow_yaw)
        if result.belief is not None and positions is not None:
            self._collect_belief(result, positions, index, stamp)

    def _arrow(self, path: str, index: int, stamp: int, at: tuple | None) -> None:
        """An arrow from ``at = (origin, yaw)``; None clears the last one shown."""
        if at is not None:
            self._arrow_shown.add(path)
            yaw = at[1]
            self._arrows[path].add(index, stamp, (at[0], (0.3 * math.cos(yaw),
                                                          0.3 * math.sin(yaw))))
        elif path in self._arrow_shown:  # no heading known: no arrow, not the last one
            self._arrows[path].add(index, stamp, None)

    def _collect_belief(self, result: FrameResult, positions: np.ndarray, index: int,
                        stamp: int) -> None:
        """The sequence filter's belief: every node holding a share of it, sized and coloured
        by its probability relative to the most probable; the filtered pose; the single-frame
        best node."""
        nodes, belief = result.belief
        nodes = np.asarray(nodes, dtype=np.int64)
        belief = np.asarray(belief, dtype=np.float64)
        shown = (nodes < len(positions)) & (belief >= BELIEF_FLOOR * belief.max())
        share = np.sqrt(belief[shown] / belief.max())
        colours = np.stack([255 * share, np.full_like(share, 60), 255 * (1 - share)], axis=1)
        self._points["map/belief"].add(index, stamp, (positions[nodes[shown]],
                                                      colours.astype(np.uint8),
                                                      (0.02 + 0.08 * share).astype(np.float32),
                                                      None))
        pose = result.pose
        self._arrow("map/pose", index, stamp,
                    None if pose is None else (np.array([pose.x, pose.y]), pose.yaw_rad))
        single = result.single
        if single is not None and single.best is not None and single.best.node < len(positions):
            self._points["map/single"].add(index, stamp, (positions[[single.best.node]],
                                                          SINGLE, 0.045, None))

    def _flush(self) -> None:
        """Send every collected row as columns."""
        rec = self.rec
        for path, rows in self._images.items():
            self._send_images(path, rows)
        for path, rows in self._points.items():
            if not rows.frames:
                continue
            lengths = np.array([len(v[0]) for v in rows.values], dtype=np.int64)
            positions = xyz(np.concatenate([np.reshape(v[0], (-1, 2)) for v in rows.values]))
            # a colour and a radius per row, or per point
            colors = np.concatenate([np.broadcast_to(np.asarray(v[1], dtype=np.uint8),
                                                     (len(v[0]), 3)) for v in rows.values])
            radii = np.concatenate([np.broadcast_to(np.asarray(v[2], dtype=np.float32),
                                                    (len(v[0]),)) for v in rows.values])
            labels = ([label for v in rows.values for label in v[3]]
                      if rows.values[0][3] is not None else None)
            columns = rr.Points3D.columns(positions=positions, colors=colors, radii=radii,
                                          labels=labels).partition(lengths)
            rr.send_columns(path, indexes=rows.indexes(), columns=columns, recording=rec)
        for path, rows in self._arrows.items():
            if not rows.frames:
                continue
            drawn = [v for v in rows.values if v is not None]
            lengths = np.array([v is not None for v in rows.values], dtype=np.int64)
            origins = xyz(np.array([v[0] for v in drawn], dtype=np.float32).reshape(-1, 2))
            vectors = xyz(np.array([v[1] for v in drawn], dtype=np.float32).reshape(-1, 2))
            colour = POSE if path == "map/pose" else CURRENT
            colors = np.tile(np.array(colour, dtype=np.uint8), (len(origins), 1))
            rr.send_columns(path, indexes=rows.indexes(), recording=rec,
                            columns=rr.Arrows3D.columns(origins=origins, vectors=vectors,
                                                        colors=colors).partition(lengths))
        if self._eyes.frames:
            rows = self._eyes
            rr.send_columns(MAP_EYE, indexes=rows.indexes(), recording=rec,
                            columns=rr.Transform3D.columns(
                                translation=np.array(rows.values, dtype=np.float32),
                                mat3x3=np.tile(EYE_ROTATION, (len(rows.frames), 1, 1))))
        for path, rows in self._series.items():
            if rows.frames:
                rr.send_columns(path, indexes=rows.indexes(), recording=rec,
                                columns=rr.Scalars.columns(
                                    scalars=np.asarray(rows.values, dtype=np.float64)))
        self._images.clear()
        self._points.clear()
        self._arrows.clear()
        self._eyes = _Rows()
        self._series.clear()
        self._pending = 0
        self._flushed_at = time.monotonic()

    def _send_images(self, path: str, rows: _Rows) -> None:
        # one send per run of frames whose images have the same shape and type
        start, n = 0, len(rows.values)
        while start < n:
            first = rows.values[start]
            stop = start + 1
            while (stop < n and rows.values[stop].shape == first.shape
                   and rows.values[stop].dtype == first.dtype):
                stop += 1
            shape = first.shape
            channels = shape[2] if first.ndim == 3 else 1
            fmt = rr.encodings.ImageFormat(
                width=shape[1], height=shape[0],
                color_model={1: "L", 3: "RGB", 4: "RGBA"}[channels],
                channel_datatype=rr.ChannelDatatype.from_np_dtype(first.dtype))
            buffer = np.stack(rows.values[start:stop]).reshape(stop - start, -1).view(np.uint8)
            rr.send_columns(path, indexes=rows.indexes(slice(start, stop)), recording=self.rec,
                            columns=rr.Image.columns(buffer=buffer, format=[fmt] * (stop - start)))
            start = stop

    def _log_graph(self, positions: np.ndarray, edges: np.ndarray) -> None:
        """The whole graph at the current time (the eye is moved apart)."""
        self._shown = np.asarray(positions, dtype=np.float32).reshape(-1, 2)
        self.rec.log("map/nodes", rr.Points3D(xyz(positions), colors=[NODE], radii=[0.03]))
        if edges.size:
            self.rec.log("map/springs", rr.LineStrips3D(strips(positions, edges),
                                                        colors=[SPRING], radii=[0.005]))
        else:
            self.rec.log("map/springs", rr.Clear(recursive=False))

    def _log_last_marks(self, nodes: np.ndarray) -> None:
        """The last frame's markers again, on the final map (its last global pass may have
        moved every node), so that the view's last frame shows them at their nodes."""
        if self._marks is None:
            return
        current, ranked, yaw = self._marks
        if current is not None and current < len(nodes):
            self.rec.log("map/current", rr.Points3D(xyz(nodes[[current]]), colors=[CURRENT],
                                                    radii=[0.06]))
        ranked = [(node, rank) for node, rank in ranked if node < len(nodes)]
        if ranked:
            self.rec.log("map/candidates", rr.Points3D(
                xyz(nodes[[node for node, _ in ranked]]), colors=[CAND], radii=[0.05],
                labels=[str(rank) for _, rank in ranked]))
            if yaw is not None:
                self.rec.log("map/heading", rr.Arrows3D(
                    origins=xyz(nodes[[ranked[0][0]]]),
                    vectors=[[0.3 * math.cos(yaw), 0.3 * math.sin(yaw), 0.0]],
                    colors=[CURRENT]))

    @staticmethod
    def _eye_transform(points: np.ndarray) -> rr.Transform3D:
        return rr.Transform3D(translation=eye_position(points), mat3x3=EYE_ROTATION)

    def warning(self, stamp_ns: int | None, text: str) -> None:
        if self._last_frame >= 0:
            self.rec.set_time("frame", sequence=self._last_frame)
        self.rec.log("log", rr.TextLog(text, level=rr.TextLogLevel.WARN))

    def finish(self, summary: Summary) -> None:
        self._flush()
        rec = self.rec
        if self._last_frame >= 0:
            self._time(self._last_frame, self._last_stamp)
        truth = None
        if summary.truth_in_map is not None and summary.node_xy is not None:
            truth = np.asarray(summary.truth_in_map, dtype=np.float32).reshape(-1, 2)
            nodes = np.asarray(summary.node_xy, dtype=np.float32).reshape(-1, 2)
            rec.log("map/truth", rr.Points3D(xyz(truth), colors=[TRUTH], radii=[0.025]))
            rec.log("map/truth_links", rr.LineStrips3D(
                np.stack([xyz(nodes), xyz(truth)], axis=1), colors=[TRUTH], radii=[0.004]))
        if summary.node_xy is not None and len(summary.node_xy):
            nodes = np.asarray(summary.node_xy, dtype=np.float32).reshape(-1, 2)
            self._log_graph(nodes, np.asarray(summary.edges, dtype=np.int64).reshape(-1, 2))
            if not self._eye_static:  # frame the final map and its ground truth
                framed = nodes if truth is None else np.concatenate([nodes, truth])
                rec.log(MAP_EYE, self._eye_transform(framed))
            self._log_last_marks(nodes)
        for line in summary.lines:
            rec.log("log", rr.TextLog(line, level=rr.TextLogLevel.INFO))

    def close(self) -> None:
        try:
            self._flush()
            self.rec.flush()
            self.rec.disconnect()
        except RuntimeError as exc:  # the SDK's own: a viewer gone, a file not writable
            raise AppmapError(f"the Rerun recording could not be sent: {exc}") from None

    def stop_serving(self) -> None:
        """Stop the server of ``serve`` (a spawned viewer stays open)."""
        if self.serve_url and self._servers:
            stop_rerun(self._servers[-1])

    def wait_while_serving(self) -> None:
        """Keep a served recording available until the user interrupts (Ctrl-C, or SIGTERM as
        ``kill PID`` sends it), then stop the server. Returns at once when nothing is served;
        leaves a spawned viewer open."""
        server = self._servers[-1] if self.serve_url else None
        if server is None:
            return

        def interrupt(_signum: int, _frame: object) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, interrupt)
        try:
            server.wait()
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
            stop_rerun(server)
