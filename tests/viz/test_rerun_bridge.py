"""The Rerun recording of a replay: verified by rerun, read back, and made in strict mode;
the map is shown upright (+y up, not mirrored) in true map coordinates."""

from __future__ import annotations

import dataclasses

import math
import subprocess
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from appmap.config import load_config
from appmap.localize.localizer import Candidate, Localization
from appmap.process import run
from appmap.records import Frame
from appmap.log.replay import Replay
from appmap.viz.sinks import FrameResult, MapSnapshot, Summary
from appmap.viz.rerun_bridge import RerunSink
from appmap.viz.viewer import rerun_binary
from tests.conftest import DATA, angle_errors_deg, heading_arrows, map_rotation

OFFICE = DATA / "office.mcap"
FRAMES = 48

PER_FRAME = {  # entity -> archetype, one row per frame
    "/camera/raw": "Image", "/camera/panorama": "Image", "/camera/filtered": "Image",
    "/descriptor/magnitude": "Image", "/descriptor/phase": "Image",
    "/map/current": "Points3D",
}
PER_MATCH = {  # one row per frame that had an earlier node to match (all but the first)
    "/map/candidates": "Points3D", "/map/heading": "Arrows3D",
    "/descriptor/distance/best": "Scalars", "/errors/position_m": "Scalars",
    "/errors/heading_deg": "Scalars",
}
#: the last frame's markers, drawn once more on the final map by finish()
AGAIN = {"/map/current", "/map/candidates", "/map/heading"}
PRESENT = {"/map/nodes": "Points3D", "/map/springs": "LineStrips3D", "/map/truth": "Points3D",
           "/map/truth_links": "LineStrips3D", "/map/eye": "Transform3D", "/log": "TextLog",
           "/timing/unwarp_ms": "Scalars", "/timing/map_ms": "Scalars",
           "/map/energy/final": "Scalars"}


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "office.rrd"
    rr.set_strict_mode(True)  # misuse of the SDK raises instead of warning
    try:
        sink = RerunSink("office", rrd=str(path))
        result = run(OFFICE, load_config(), sink=sink)
        sink.close()
    finally:
        rr.set_strict_mode(False)
    return path, result


@pytest.fixture(scope="module")
def recording(replay) -> Path:
    return replay[0]


def _rows(path: Path) -> tuple[Counter, dict[str, set[str]]]:
    rows: Counter = Counter()
    archetypes: dict[str, set[str]] = defaultdict(set)
    for chunk in RrdReader(path).store().stream():
        entity = str(chunk.entity_path)
        rows[entity] += chunk.num_rows
        for name in chunk.to_record_batch().schema.names:
            if ":" in name:
                archetypes[entity].add(name.split(":")[0].rsplit("/", 1)[-1])
    return rows, archetypes


def test_rrd_verifies(recording: Path) -> None:
    out = subprocess.run([rerun_binary(), "rrd", "verify", str(recording)], capture_output=True,
                         text=True, timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"},
                         check=False)
    assert out.returncode == 0, out.stdout + out.stderr


def test_every_stage_is_in_the_recording(recording: Path) -> None:
    rows, archetypes = _rows(recording)
    for entity, archetype in PER_FRAME.items():
        assert rows[entity] == FRAMES + (entity in AGAIN), (entity, rows[entity])
        assert archetype in archetypes[entity], (entity, archetypes[entity])
    for entity, archetype in PER_MATCH.items():
        assert rows[entity] == FRAMES - 1 + (entity in AGAIN), (entity, rows[entity])
        assert archetype in archetypes[entity], (entity, archetypes[entity])
    for entity, archetype in PRESENT.items():
        assert rows[entity] >= 1, entity
        assert archetype in archetypes[entity], (entity, archetypes[entity])


def test_blueprint_is_embedded(recording: Path) -> None:
    assert RrdReader(recording).blueprints(), "no default blueprint in the recording"


def test_embedded_log_shares_the_time_axis(tmp_path) -> None:
    path = tmp_path / "embed.rrd"
    sink = RerunSink("office", rrd=str(path), embed_log=str(OFFICE))
    run(OFFICE, load_config(), sink=sink)
    sink.close()
    timelines: dict[str, set[str]] = defaultdict(set)
    rows: Counter = Counter()
    for chunk in RrdReader(path).store().stream():
        timelines[str(chunk.entity_path)] |= set(chunk.timeline_names)
        if not chunk.is_static:
            rows[str(chunk.entity_path)] += chunk.num_rows
    assert rows["/camera/omni/image_raw"] == FRAMES  # the raw topic, as recorded
    assert "message_log_time" in timelines["/camera/omni/image_raw"]
    assert "message_log_time" in timelines["/camera/panorama"]


def _latest(path: Path, entity: str, component: str):
    """The value of ``component`` (e.g. ``"Points3D:positions"``) on ``entity``: the static
    one, or else the one at the highest ``frame``."""
    best = None
    for chunk in RrdReader(path).store().stream():
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        values = batch.column(component).to_pylist()
        frames = (batch.column("frame").to_pylist() if "frame" in batch.schema.names
                  else [math.inf] * len(values))
        for frame, value in zip(frames, values):
            if value is not None and (best is None or frame >= best[0]):
                best = (frame, value)
    assert best is not None, (entity, component)
    return best[1]


def _map_view(path: Path) -> dict[str, list]:
    """The blueprint components of the view named Map, by name."""
    reader = RrdReader(path)
    found: dict[str, dict[str, list]] = defaultdict(dict)
    for chunk in reader.store(store=reader.blueprints()[0]).stream():
        entity = str(chunk.entity_path)
        view = "/".join(entity.split("/")[:3])  # /view/<id>[/<property>]
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                found[view][name] = batch.column(name).to_pylist()[-1]
    views = [v for v in found.values() if v.get("ViewBlueprint:display_name") == ["Map"]]
    assert len(views) == 1, "no single view named Map in the blueprint"
    return views[0]


def test_map_is_upright_in_true_coordinates(replay) -> None:
    """The Map view shows +x right and +y up (a 2-D view would draw +y down, mirroring the
    map), the whole map in view, and the map data in its own coordinates (not negated)."""
    path, result = replay
    # a 3-D view of the map frame, z up and right-handed, looking through map/eye
    view = _map_view(path)
    assert view["ViewBlueprint:class_identifier"] == ["3D"]
    assert view["ViewBlueprint:space_origin"] == ["map"]
    assert view["EyeControls3D:tracking_entity"] == ["map/eye"]
    z_up = rr.components.ViewCoordinatesBatch(rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    assert _latest(path, "/map", "ViewCoordinates:xyz") == z_up.as_arrow_array().to_pylist()

    # the final map as logged is the run's map, at z = 0, y not flipped
    nodes = np.asarray(_latest(path, "/map/nodes", "Points3D:positions"))
    expected = np.asarray(result.summary.node_xy, dtype=np.float32)
    np.testing.assert_allclose(nodes[:, :2], expected, atol=1e-6)
    assert np.all(nodes[:, 2] == 0.0)
    # the serpentine starts at y = 0 and goes up to y = 3.5 m (a flipped y would go down);
    # the map with odometry is office's dead reckoning (no closure on its 0.5 m grid can be
    # verified, docs/mapping.md), which ends at y = 2.9 m
    truth = np.asarray(result.summary.truth_xy)
    assert nodes[0, 1] < 0.3 and nodes[-1, 1] > 0.75 * (truth[-1, 1] - truth[0, 1])

    # project the nodes through the eye: camera axes (right, down, forward) in the map frame
    eye_xyz = _latest(path, "/map/eye", "Pinhole:camera_xyz")
    assert eye_xyz == rr.components.ViewCoordinatesBatch(
        rr.ViewCoordinates.RDF).as_arrow_array().to_pylist()
    rotation = np.asarray(_latest(path, "/map/eye", "Transform3D:mat3x3")).reshape(3, 3).T
    origin = np.asarray(_latest(path, "/map/eye", "Transform3D:translation")).reshape(3)
    camera = (nodes - origin) @ rotation  # rows: (right, down, forward) per node
    assert np.all(camera[:, 2] > 0), "map behind the eye"
    screen_right, screen_up = camera[:, 0] / camera[:, 2], -camera[:, 1] / camera[:, 2]
    # along the map's axes: +x goes right on screen, +y goes up (a mirror flips one of them)
    assert np.corrcoef(nodes[:, 0], screen_right)[0, 1] > 0.99
    assert np.corrcoef(nodes[:, 1], screen_up)[0, 1] > 0.99
    assert np.linalg.det(rotation) > 0
    # and every node is inside the vertical field of view (a square's worth of it)
    focal = _latest(path, "/map/eye", "Pinhole:image_from_camera")[0][0]
    height = _latest(path, "/map/eye", "Pinhole:resolution")[0][1]
    half_fov = (height / 2) / focal
    assert np.all(np.abs(screen_right) < half_fov) and np.all(np.abs(screen_up) < half_fov)

    # the heading arrows lie on the floor
    vectors = np.asarray(_latest(path, "/map/heading", "Arrows3D:vectors"))
    assert np.all(vectors[:, 2] == 0.0) and np.all(np.hypot(vectors[:, 0], vectors[:, 1]) > 0)


def test_heading_arrows_point_the_way_the_robot_faces(replay) -> None:
    """map/heading is the frame's heading in the map frame (its best node's heading plus the
    heading relative to the node), not the relative heading alone: after the map's rotation
    onto the ground truth it follows the true yaw of the serpentine drive (rows alternately
    along +x and -x), and at the last frame the robot drives along -x."""
    path, result = replay
    arrows = heading_arrows(path)
    assert len(arrows) == FRAMES - 1 and all(a is not None for a in arrows.values())
    truth = {f.index: f.truth.yaw_rad for f in Replay(OFFICE)}
    turn = map_rotation(result.summary.node_xy, result.summary.truth_xy)
    error = np.abs(angle_errors_deg(arrows, truth, turn))
    # measured: median 11 deg, 39 of 47 within 25 deg (the relative heading to an earlier node
    # a step away or more); the relative heading alone: median 30 deg, 21 within 25 deg
    assert np.median(error) < 15.0 and np.mean(error < 25.0) >= 0.75
    origin, vector = arrows[FRAMES - 1]
    assert vector[0] < -0.95 * np.hypot(vector[0], vector[1])  # along -x in the map frame
    assert error[-1] < 10.0
    nodes = np.asarray(result.summary.node_xy)
    assert np.min(np.hypot(*(nodes - origin[:2]).T)) < 0.2  # drawn at a node (of that time)


def test_no_heading_arrow_without_odometry(tmp_path) -> None:
    """An appearance-only layout's frame is arbitrary up to a rotation and a reflection: its
    nodes have no heading in it, and no arrow is drawn (not a wrong one). (Without the order
    prior: with it, office's drive is mapped by its visual odometry, whose frame has headings.)"""
    path = tmp_path / "appearance.rrd"
    sink = RerunSink("office", rrd=str(path))
    config = load_config(use_odometry=False)
    config = dataclasses.replace(config, map=dataclasses.replace(
        config.map, appearance=dataclasses.replace(config.map.appearance, order_prior=False)))
    run(OFFICE, config, sink=sink)
    sink.close()
    rows, _ = _rows(path)
    assert rows["/map/candidates"] == FRAMES  # and once more on the final map
    assert heading_arrows(path) == {} and rows["/map/heading"] == 0


def _result(index: int, heading: float | None) -> FrameResult:
    image = np.zeros((4, 8), np.float32)
    frame = Frame(index=index, stamp_ns=1000 + index, image=np.zeros((4, 8), np.uint8))
    best = Candidate(rank=1, node=0, map_stamp_ns=0, distance=1.0, heading_rad=0.0)
    return FrameResult(frame=frame, panorama=image, filtered=image, position=np.zeros(4),
                       orientation=np.zeros(4), localization=Localization(0, (best,), 1.0),
                       map=None, timings_s={}, map_heading_rad=heading)


def test_unknown_heading_clears_the_arrow(tmp_path) -> None:
    """Where the best node's heading is unknown no arrow is drawn: none before the first
    known heading, an empty row (so the last arrow does not stay on screen) after it."""
    path = tmp_path / "clear.rrd"
    sink = RerunSink("synthetic", rrd=str(path), flush_frames=2)
    sink.reference_map(np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[0, 1]]))
    for index, heading in enumerate([None, math.pi / 2, None, math.pi]):
        sink.frame(_result(index, heading))
    sink.finish(Summary(0, 0, {}, 2, 1, ()))
    sink.close()
    arrows = heading_arrows(path)
    assert sorted(arrows) == [1, 2, 3] and arrows[2] is None
    for index, yaw in ((1, math.pi / 2), (3, math.pi)):
        origin, vector = arrows[index]
        np.testing.assert_allclose(origin, [1.0, 2.0, 0.0])
        np.testing.assert_allclose(vector, [0.3 * math.cos(yaw), 0.3 * math.sin(yaw), 0.0],
                                   atol=1e-6)


def _per_frame(path: Path, entity: str, component: str) -> dict[int, list]:
    """``component`` of ``entity`` by frame (the last row logged at a frame wins)."""
    out: dict[int, list] = {}
    for chunk in RrdReader(path).store().stream():
        if str(chunk.entity_path) != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        for frame, value in zip(batch.column("frame").to_pylist(),
                                batch.column(component).to_pylist()):
            out[frame] = value
    return out


def _snapshot_result(index: int, positions: np.ndarray, nodes: list[int]) -> FrameResult:
    image = np.zeros((4, 8), np.float32)
    frame = Frame(index=index, stamp_ns=1000 + index, image=np.zeros((4, 8), np.uint8))
    candidates = tuple(Candidate(rank=r + 1, node=n, map_stamp_ns=n, distance=1.0 + r,
                                 heading_rad=0.0) for r, n in enumerate(nodes))
    edges = np.array([[i, i + 1] for i in range(len(positions) - 1)], dtype=np.int64)
    snap = MapSnapshot(positions=positions, edges=edges.reshape(-1, 2), energy=np.zeros(0),
                       new_node=len(positions) - 1)
    return FrameResult(frame=frame, panorama=image, filtered=image, position=np.zeros(4),
                       orientation=np.zeros(4), localization=Localization(0, candidates, 1.0),
                       map=snap, timings_s={}, map_heading_rad=0.5)


def test_matched_node_markers_are_drawn_on_their_nodes(tmp_path) -> None:
    """The markers of the matched nodes (1-3) and the current node lie on the nodes the Map
    view shows at that frame, though the graph is logged only every few frames, its nodes
    jump (a loop closure, a new layout) between two of them, and the last global pass moves
    every node at the end."""
    path = tmp_path / "markers.rrd"
    sink = RerunSink("synthetic", rrd=str(path), map_every=4, flush_frames=3)
    rng = np.random.default_rng(1)
    base = rng.uniform(0, 5, size=(40, 2))
    frames = 30
    for index in range(frames):
        positions = base[:index + 10].copy()
        if index >= 13:  # everything moves by 2 m at frame 13, and drifts slowly after it
            positions += [2.0, -1.0]
        positions += 0.001 * index
        sink.frame(_snapshot_result(index, positions, [3, 0, index + 5]))
    final = base[:frames + 9] @ np.array([[0.0, -1.0], [1.0, 0.0]])  # the last pass turns it
    sink.finish(Summary(frames, frames, {}, len(final), len(final) - 1, (), node_xy=final,
                        edges=np.array([[0, 1]])))
    sink.close()
    nodes = _per_frame(path, "/map/nodes", "Points3D:positions")
    marks = _per_frame(path, "/map/candidates", "Points3D:positions")
    arrows = _per_frame(path, "/map/heading", "Arrows3D:origins")
    assert sorted(marks) == list(range(frames))
    for index in range(frames):
        shown = np.asarray(nodes[max(f for f in nodes if f <= index)])
        drawn = np.asarray(marks[index])
        for node, point in zip([3, 0, index + 5], drawn):
            np.testing.assert_allclose(point, shown[node], atol=1e-5, err_msg=str(index))
        np.testing.assert_allclose(arrows[index][0], shown[3], atol=1e-5)
    # the last frame, where the viewer opens: on the final map
    np.testing.assert_allclose(np.asarray(marks[frames - 1])[:, :2],
                               final[[3, 0, frames + 4]], atol=1e-5)


def test_the_descriptor_panel_is_not_a_sliver(replay) -> None:
    path, _ = replay
    for chunk in RrdReader(path).store().stream():
        if str(chunk.entity_path) != "/descriptor/magnitude":
            continue
        formats = chunk.to_record_batch().column("Image:format").to_pylist()
        for fmt in formats:
            width, height = fmt[0]["width"], fmt[0]["height"]
            assert 3.0 <= width / height <= 6.0, (width, height)  # 56 x 16 would be 0.29
