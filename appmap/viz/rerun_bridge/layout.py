"""The recording's look: the default viewer layout (blueprint), colours and sizes, and the
conversions of arrays into what the Map view draws (images as 8-bit, map points at z = 0,
the eye above the map). See :mod:`appmap.viz.rerun_bridge` for the entity tree."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import rerun.blueprint as rrb
from rerun.components import LineStrip3DBatch

#: The timestamp timeline: the name Rerun's MCAP reader gives the messages' log time, so that
#: the stages and the log's raw topics (``--embed-log``) share one time axis.
LOG_TIME = "message_log_time"

GREY = (150, 150, 150)
NODE = (70, 130, 230)
SPRING = (120, 120, 160)
CURRENT = (255, 80, 40)
TRUTH = (60, 200, 90)
CAND = (250, 200, 40)
POSE = (220, 40, 200)
SINGLE = (40, 220, 230)
#: Belief below this share of the frame's most probable node is not drawn.
BELIEF_FLOOR = 1e-3

#: The entity the Map view looks through (a pinhole camera straight above the map).
MAP_EYE = "map/eye"
EYE_FOV_Y = math.radians(50.0)
#: The eye's pose in the map frame: its RDF axes (right, down, forward) are +x, -y, -z, i.e. it
#: looks down at the floor with +x to the right and +y up on screen (not mirrored).
EYE_ROTATION = np.diag([1.0, -1.0, -1.0]).astype(np.float32)
EYE_MARGIN_M = 0.3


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
                # 3-D, seen from above: a 2-D view would draw the map's +y downwards
                rrb.Spatial3DView(name="Map", origin="map",
                                  contents=["map/nodes", "map/springs", "map/current",
                                            "map/heading", "map/candidates", "map/belief",
                                            "map/pose", "map/single", "map/truth",
                                            "map/truth_links", MAP_EYE],
                                  eye_controls=rrb.EyeControls3D(tracking_entity=MAP_EYE),
                                  line_grid=rrb.LineGrid3D(visible=True, spacing=1.0)),
                rrb.TextLogView(name="Log", origin="log"),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="Position error (m)", origin="errors/position_m"),
                rrb.TimeSeriesView(name="Heading error (deg)", origin="errors/heading_deg"),
                rrb.TimeSeriesView(name="Descriptor distance", origin="descriptor/distance"),
                rrb.TimeSeriesView(name="Map energy", origin="map/energy/final"),
                rrb.TimeSeriesView(name="Stage timing (ms)", origin="timing"),
            ),
            column_shares=[2, 3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def to_u8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    lo, hi = float(np.min(image)), float(np.max(image))
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    return ((image - lo) * scale).astype(np.uint8)


def readable(image: np.ndarray, aspect: float = 4.0) -> np.ndarray:
    """``image`` (h, w) with its columns or rows repeated (nearest neighbour, whole pixels)
    to about ``aspect`` times as wide as high, the panorama's shape: a 56 x 16 Fourier
    signature or a 1 x 100 vector would be a sliver in its panel."""
    h, w = image.shape[:2]
    if w < aspect * h:
        return np.repeat(image, max(1, round(aspect * h / w)), axis=1)
    return np.repeat(image, max(1, round(w / (aspect * h))), axis=0)


def xyz(xy: np.ndarray) -> np.ndarray:
    """Map points (n, 2) as 3-D points (n, 3) on the floor, z = 0."""
    xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
    out = np.zeros((len(xy), 3), dtype=np.float32)
    out[:, :2] = xy
    return out


def strips(positions: np.ndarray, edges: np.ndarray) -> pa.Array:
    """The springs as two-point 3-D line strips at z = 0, built as one Arrow array (no loop
    per strip)."""
    points = xyz(positions)[edges].reshape(-1)
    kind = LineStrip3DBatch._ARROW_DATATYPE
    inner = pa.FixedSizeListArray.from_arrays(pa.array(points, type=pa.float32()),
                                              type=kind.value_type)
    offsets = pa.array(np.arange(0, 2 * len(edges) + 1, 2, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, inner, type=kind)


def eye_position(points: np.ndarray, fov_y: float = EYE_FOV_Y,
                 margin: float = EYE_MARGIN_M) -> np.ndarray:
    """Where ``map/eye`` goes to frame ``points`` (n, 2) from above: (x, y, height) over the
    centre of their bounding box, high enough that the larger side plus a margin fits the
    vertical field of view (the Map view is about as wide as high, or wider)."""
    points = np.asarray(points).reshape(-1, 2)
    if not len(points):
        points = np.zeros((1, 2), dtype=np.float32)
    lo, hi = points.min(axis=0), points.max(axis=0)
    half = max(float(max(hi[0] - lo[0], hi[1] - lo[1])) / 2.0 + margin, 0.5)
    return np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0,
                     half / math.tan(fov_y / 2.0)], dtype=np.float32)


