"""The Rerun bridge: the only module that imports ``rerun``.

:class:`RerunSink` receives each stage's output from the pipeline and logs it into one entity
tree that mirrors the stages::

    camera/raw, camera/panorama, camera/filtered       images
    descriptor/magnitude, descriptor/phase             the descriptor as images
    descriptor/distance/best, .../second               distance to the best two nodes
    map/nodes, map/springs, map/current, map/heading   the spring graph in the map frame
    map/candidates                                     the top-k nodes of the frame
    map/truth, map/truth_links                         ground truth after similarity alignment
    map/energy                                         relaxation energy of each insertion
    errors/position_m, errors/heading_deg              against ground truth
    timing/<stage>_ms                                  per-stage timing
    log                                                warnings and the summary

Time series are collected and sent as columns at the end (``send_columns``), which keeps the
per-frame cost to the images and the map. Timelines: ``frame`` (sequence) and ``log_time``
(timestamp, so the log's raw topics line up when embedded with ``--embed-log``).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from appmap.sinks import FrameResult, Summary

__all__ = ["RerunSink", "blueprint"]

_GREY = (150, 150, 150)
_NODE = (70, 130, 230)
_SPRING = (120, 120, 160)
_CURRENT = (255, 80, 40)
_TRUTH = (60, 200, 90)
_CAND = (250, 200, 40)


def blueprint() -> rrb.Blueprint:
    """The default layout: frames and panoramas left, the map centre, plots right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="Raw frame", origin="camera/raw"),
                rrb.Spatial2DView(name="Panorama", origin="camera/panorama"),
                rrb.Spatial2DView(name="Filtered", origin="camera/filtered"),
                rrb.Spatial2DView(name="Descriptor magnitude", origin="descriptor/magnitude"),
                row_shares=[3, 1, 1, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="Map", origin="map",
                                  contents=["map/nodes", "map/springs", "map/current",
                                            "map/heading", "map/candidates", "map/truth",
                                            "map/truth_links"]),
                rrb.TextLogView(name="Log", origin="log"),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="Position error (m)", origin="errors/position_m"),
                rrb.TimeSeriesView(name="Heading error (deg)", origin="errors/heading_deg"),
                rrb.TimeSeriesView(name="Descriptor distance", origin="descriptor/distance"),
                rrb.TimeSeriesView(name="Relaxation energy", origin="map/energy/final"),
                rrb.TimeSeriesView(name="Stage timing (ms)", origin="timing"),
            ),
            column_shares=[2, 3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def _to_u8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    lo, hi = float(np.min(image)), float(np.max(image))
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    return ((image - lo) * scale).astype(np.uint8)


class RerunSink:
    """Logs every stage of a replay to Rerun: a file, a spawned viewer, a running viewer, or
    a server on 127.0.0.1.

    Parameters
    ----------
    name : recording name (the log's file stem)
    rrd : write the recording to this file
    spawn : start a native viewer and stream to it
    connect : stream to a running viewer at this URL
    serve : serve the recording on 127.0.0.1 for a browser
    embed_log : also log the raw topics of this MCAP file (Rerun's MCAP loader)
    map_every : log the whole map graph at most this often for large maps (frames)
    """

    def __init__(self, name: str, *, rrd: str | None = None, spawn: bool = False,
                 connect: str | None = None, serve: bool = False, embed_log: str | None = None,
                 max_map_logs: int = 400) -> None:
        self.rec = rr.RecordingStream("appmap", recording_id=None)
        self.rec.send_recording_name(name)
        bp = blueprint()
        sinks = []
        if rrd:
            sinks.append(rr.FileSink(rrd))
        if connect:
            sinks.append(rr.GrpcSink(connect))
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=bp)
        if spawn:
            self.rec.spawn(default_blueprint=bp, connect=not sinks)
            if sinks:
                self.rec.set_sinks(*sinks, rr.GrpcSink(), default_blueprint=bp)
        if serve:
            url = self.rec.serve_grpc(default_blueprint=bp)
            rr.serve_web_viewer(connect_to=url, open_browser=False)
        self.max_map_logs = max_map_logs
        self._times: list[int] = []
        self._frames: list[int] = []
        self._series: dict[str, list[tuple[int, float]]] = defaultdict(list)
        self._energy_steps: list[float] = []
        self._energy_frame: list[int] = []
        self._map_logged_at = -10**9
        self._last_map = None
        self._last_frame = -1
        if embed_log:
            rr.log_file_from_path(embed_log, entity_path_prefix="log_topics", recording=self.rec)

    # -- the Sink protocol
    def camera(self, frame_shape: tuple[int, ...]) -> None:
        pass

    def reference_map(self, positions: np.ndarray, edges: np.ndarray) -> None:
        self._last_map = np.asarray(positions, dtype=np.float32).reshape(-1, 2)
        self.rec.set_time("frame", sequence=0)
        self._log_graph(self._last_map, np.asarray(edges, dtype=np.int64).reshape(-1, 2))

    def _time(self, index: int, stamp_ns: int) -> None:
        self.rec.set_time("frame", sequence=index)
        self.rec.set_time("log_time", timestamp=np.datetime64(int(stamp_ns), "ns"))

    def frame(self, result: FrameResult) -> None:
        frame = result.frame
        self._time(frame.index, frame.stamp_ns)
        self._frames.append(frame.index)
        self._times.append(frame.stamp_ns)
        self._last_frame = frame.index
        rec = self.rec
        rec.log("camera/raw", rr.Image(_to_u8(np.asarray(frame.image))))
        rec.log("camera/panorama", rr.Image(_to_u8(result.panorama)))
        rec.log("camera/filtered", rr.Image(_to_u8(result.filtered)))
        self._log_descriptor(result)
        for stage, seconds in result.timings_s.items():
            self._series[f"timing/{stage}_ms"].append((frame.index, seconds * 1e3))
        loc = result.localization
        if loc is not None and loc.candidates:
            self._series["descriptor/distance/best"].append(
                (frame.index, loc.candidates[0].distance))
            if len(loc.candidates) > 1:
                self._series["descriptor/distance/second"].append(
                    (frame.index, loc.candidates[1].distance))
            self._series["descriptor/confidence"].append((frame.index, loc.confidence))
        if result.position_error_m is not None:
            self._series["errors/position_m"].append((frame.index, result.position_error_m))
        if result.heading_error_deg is not None:
            self._series["errors/heading_deg"].append((frame.index, result.heading_error_deg))
        self._log_map(result)

    def _log_descriptor(self, result: FrameResult) -> None:
        orient = np.asarray(result.orientation)
        if np.iscomplexobj(orient) and orient.ndim == 2:
            mag = np.log1p(np.abs(orient))
            self.rec.log("descriptor/magnitude", rr.Image(_to_u8(mag.astype(np.float32))))
            phase = (np.angle(orient) + math.pi) / (2 * math.pi)
            self.rec.log("descriptor/phase", rr.Image(_to_u8(phase.astype(np.float32))))
        else:
            pos = np.asarray(result.position, dtype=np.float32)
            self.rec.log("descriptor/magnitude", rr.Image(_to_u8(pos[None, :])))

    def _log_map(self, result: FrameResult) -> None:
        snap = result.map
        rec = self.rec
        if snap is not None:
            positions = np.asarray(snap.positions, dtype=np.float32).reshape(-1, 2)
            self._last_map = positions
            n = len(positions)
            if snap.energy.size:
                self._series["map/energy/final"].append((result.frame.index,
                                                         float(snap.energy[-1])))
                self._series["map/energy/steps"].append((result.frame.index,
                                                         float(snap.energy.size)))
            every = max(1, math.ceil(n / self.max_map_logs))
            if result.frame.index - self._map_logged_at >= every:
                self._map_logged_at = result.frame.index
                self._log_graph(positions, np.asarray(snap.edges).reshape(-1, 2))
            if n:
                rec.log("map/current", rr.Points2D(positions[snap.new_node][None],
                                                   colors=[_CURRENT], radii=[0.06]))
        loc = result.localization
        positions = self._last_map
        if loc is not None and positions is not None and loc.candidates:
            nodes = [c.node for c in loc.candidates if c.node < len(positions)]
            rec.log("map/candidates", rr.Points2D(positions[nodes], colors=[_CAND],
                                                  radii=[0.05], labels=[str(c.rank) for c in
                                                                        loc.candidates]))
            best = loc.candidates[0]
            if best.node < len(positions):
                yaw = best.heading_rad
                vec = 0.3 * np.array([[math.cos(yaw), math.sin(yaw)]], dtype=np.float32)
                rec.log("map/heading", rr.Arrows2D(origins=positions[best.node][None],
                                                   vectors=vec, colors=[_CURRENT]))

    def _log_graph(self, positions: np.ndarray, edges: np.ndarray) -> None:
        self.rec.log("map/nodes", rr.Points2D(positions, colors=[_NODE], radii=[0.03]))
        if edges.size:
            strips = positions[edges]
            self.rec.log("map/springs", rr.LineStrips2D(strips, colors=[_SPRING], radii=[0.005]))
        else:
            self.rec.log("map/springs", rr.Clear(recursive=False))

    def warning(self, stamp_ns: int | None, text: str) -> None:
        if self._last_frame >= 0:
            self.rec.set_time("frame", sequence=self._last_frame)
        self.rec.log("log", rr.TextLog(text, level=rr.TextLogLevel.WARN))

    def finish(self, summary: Summary) -> None:
        rec = self.rec
        if self._last_frame >= 0:
            self.rec.set_time("frame", sequence=self._last_frame)
        if summary.node_xy is not None and len(summary.node_xy):
            self._log_graph(np.asarray(summary.node_xy, dtype=np.float32),
                            np.asarray(summary.edges, dtype=np.int64).reshape(-1, 2))
        if summary.truth_in_map is not None and summary.node_xy is not None:
            truth = np.asarray(summary.truth_in_map, dtype=np.float32)
            nodes = np.asarray(summary.node_xy, dtype=np.float32)
            rec.log("map/truth", rr.Points2D(truth, colors=[_TRUTH], radii=[0.025]))
            rec.log("map/truth_links", rr.LineStrips2D(np.stack([nodes, truth], axis=1),
                                                       colors=[_TRUTH], radii=[0.004]))
        for line in summary.lines:
            rec.log("log", rr.TextLog(line, level=rr.TextLogLevel.INFO))
        for path, values in self._series.items():
            if not values:
                continue
            idx = np.array([v[0] for v in values], dtype=np.int64)
            vals = np.array([v[1] for v in values], dtype=np.float64)
            stamps = np.array([self._stamp_of(i) for i in idx], dtype="datetime64[ns]")
            rr.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=idx),
                                           rr.TimeColumn("log_time", timestamp=stamps)],
                            columns=rr.Scalars.columns(scalars=vals), recording=rec)
        self._series.clear()

    def _stamp_of(self, index: int) -> int:
        # frames arrive with increasing index; look the stamp up by position
        k = int(np.searchsorted(np.asarray(self._frames), index))
        return self._times[min(k, len(self._times) - 1)]

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
