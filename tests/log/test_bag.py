"""A ROS 2 bag folder as ``ros2 bag record`` writes it (metadata.yaml and split .mcap files) is
a log for every command: its parts read as one log, in the order metadata.yaml lists them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.highlevel import AnyReader

from appmap.log.bag import open_log
from appmap.log.replay import Replay
from tests.conftest import DATA

OFFICE = DATA / "office.mcap"
ENV = {**os.environ, "CI": "1"}

_METADATA = """\
rosbag2_bagfile_information:
  version: 5
  storage_identifier: mcap
  duration:
    nanoseconds: {duration}
  starting_time:
    nanoseconds_since_epoch: {start}
  message_count: {count}
  topics_with_message_count:
{topics}
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
{files}
  files:
{file_info}
"""


def split_bag(source: Path, folder: Path, parts: int, order: list[int] | None = None) -> Path:
    """``source`` split by time into ``parts`` MCAP files in ``folder`` with the metadata.yaml
    of rosbag2; the appmap.camera record in the first part only (as a recorder writes it
    once). ``order``: the order metadata.yaml lists the parts in (default: as recorded)."""
    folder.mkdir()
    with source.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages())
    per = -(-len(messages) // parts)
    names, infos = [], []
    counts: dict[str, int] = {}
    for k in range(parts):
        chunk = messages[k * per:(k + 1) * per]
        name = f"bag_{k}.mcap"
        names.append(name)
        with (folder / name).open("wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library="appmap tests")
            schema_ids, channel_ids = {}, {}
            for schema in summary.schemas.values():
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                               schema.data)
            for channel in summary.channels.values():
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[channel.schema_id],
                    dict(channel.metadata))
            if k == 0:
                for record in metadata:
                    writer.add_metadata(record.name, dict(record.metadata))
            for _, channel, message in chunk:
                writer.add_message(channel_ids[channel.id], message.log_time, message.data,
                                   message.publish_time)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
            writer.finish()
        infos.append((name, chunk[0][2].log_time, chunk[-1][2].log_time - chunk[0][2].log_time,
                      len(chunk)))
    listed = [names[i] for i in (order or range(parts))]
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    topics = "\n".join(
        f"    - topic_metadata:\n        name: {topic}\n        type: {types[topic]}\n"
        f"        serialization_format: cdr\n        offered_qos_profiles: \"\"\n"
        f"      message_count: {n}" for topic, n in counts.items())
    file_info = "\n".join(
        f"    - path: {name}\n      starting_time:\n        nanoseconds_since_epoch: {t0}\n"
        f"      duration:\n        nanoseconds: {dt}\n      message_count: {n}"
        for name, t0, dt, n in infos)
    start = messages[0][2].log_time
    (folder / "metadata.yaml").write_text(_METADATA.format(
        duration=messages[-1][2].log_time - start, start=start, count=len(messages),
        topics=topics, files="\n".join(f"    - {n}" for n in listed), file_info=file_info))
    return folder


def test_a_split_bag_reads_as_one_log_in_order(tmp_path: Path) -> None:
    bag = split_bag(OFFICE, tmp_path / "office_bag", 3)
    with AnyReader([bag]) as reader:  # the fixture is a bag as rosbags reads one
        assert reader.message_count == 4 * 48
    whole = list(Replay(OFFICE))
    parts = list(Replay(bag))
    assert [f.stamp_ns for f in parts] == [f.stamp_ns for f in whole]
    assert all((a.image == b.image).all() and a.odom == b.odom and a.truth == b.truth
               for a, b in zip(whole, parts))


def test_every_command_takes_a_bag_folder(tmp_path: Path) -> None:
    bag = split_bag(OFFICE, tmp_path / "office_bag", 2)
    info = subprocess.run([sys.executable, "-m", "appmap", "info", str(bag)],
                          capture_output=True, text=True, timeout=120, env=ENV)
    assert info.returncode == 0, info.stderr
    assert "/camera/omni/image_raw" in info.stdout and "48" in info.stdout
    nodes_bag, nodes_file = tmp_path / "bag.csv", tmp_path / "file.csv"
    for log, nodes in ((bag, nodes_bag), (OFFICE, nodes_file)):
        out = subprocess.run([sys.executable, "-m", "appmap", "process", str(log), "--map",
                              str(bag), "--nodes", str(nodes)],
                             capture_output=True, text=True, timeout=300, env=ENV)
        assert out.returncode == 0, out.stderr
        assert "frames: 48 used, 0 skipped" in out.stdout
    assert nodes_bag.read_text() == nodes_file.read_text()


def test_the_parts_are_read_in_the_order_metadata_yaml_lists_them(tmp_path: Path) -> None:
    bag = split_bag(OFFICE, tmp_path / "office_bag", 2, order=[1, 0])
    scanner = open_log(bag)
    assert [f.name for f in scanner.files] == ["bag_1.mcap", "bag_0.mcap"]
    times = [t for _, t, _, _ in scanner.messages()]
    half = len(times) // 2
    assert min(times[:half]) > max(times[half:])  # the later part first, as listed


def test_a_folder_that_is_not_a_bag_is_one_line(tmp_path: Path) -> None:
    folder = tmp_path / "empty"
    folder.mkdir()
    out = subprocess.run([sys.executable, "-m", "appmap", "process", str(folder)],
                         capture_output=True, text=True, timeout=120, env=ENV)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "without metadata.yaml" in out.stderr and len(out.stderr.strip().splitlines()) == 1
