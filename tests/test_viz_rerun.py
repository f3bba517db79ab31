"""The Rerun recording of a replay: verified by rerun, read back, and made in strict mode."""

from __future__ import annotations

import subprocess
from collections import Counter, defaultdict
from pathlib import Path

import pytest
import rerun as rr
from rerun.chunk import RrdReader

from appmap.config import load_config
from appmap.process import run
from appmap.viz_rerun import RerunSink
from tests.conftest import DATA, rerun_cli

OFFICE = DATA / "office.mcap"
FRAMES = 48

PER_FRAME = {  # entity -> archetype, one row per frame
    "/camera/raw": "Image", "/camera/panorama": "Image", "/camera/filtered": "Image",
    "/descriptor/magnitude": "Image", "/descriptor/phase": "Image",
    "/map/current": "Points2D",
}
PER_MATCH = {  # one row per frame that had an earlier node to match (all but the first)
    "/map/candidates": "Points2D", "/map/heading": "Arrows2D",
    "/descriptor/distance/best": "Scalars", "/errors/position_m": "Scalars",
    "/errors/heading_deg": "Scalars",
}
PRESENT = {"/map/nodes": "Points2D", "/map/springs": "LineStrips2D", "/map/truth": "Points2D",
           "/map/truth_links": "LineStrips2D", "/log": "TextLog",
           "/timing/unwarp_ms": "Scalars", "/timing/map_ms": "Scalars",
           "/map/energy/final": "Scalars"}


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "office.rrd"
    rr.set_strict_mode(True)  # misuse of the SDK raises instead of warning
    try:
        sink = RerunSink("office", rrd=str(path))
        run(OFFICE, load_config(), sink=sink)
        sink.close()
    finally:
        rr.set_strict_mode(False)
    return path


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
    out = subprocess.run([rerun_cli(), "rrd", "verify", str(recording)], capture_output=True,
                         text=True, timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stdout + out.stderr


def test_every_stage_is_in_the_recording(recording: Path) -> None:
    rows, archetypes = _rows(recording)
    for entity, archetype in PER_FRAME.items():
        assert rows[entity] == FRAMES, (entity, rows[entity])
        assert archetype in archetypes[entity], (entity, archetypes[entity])
    for entity, archetype in PER_MATCH.items():
        assert rows[entity] == FRAMES - 1, (entity, rows[entity])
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
