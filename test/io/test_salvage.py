"""io/salvage.py: a damaged MCAP gives back exactly its complete, decodable messages, whatever the
cut, the chunking or the compression; nothing is invented and every failure is one RecordingError line."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from marsupial_deploy_ros.io import messages as msgs
from marsupial_deploy_ros.io.bags import load_decision_points, write_decision_points
from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.io.messages import DecisionPointRecord


def points(stages: int, carriers=("a", "b")) -> list[DecisionPointRecord]:
    return [
        DecisionPointRecord(1_000 * j + c, cid, j, True, float(j) + 0.5 * c, (float(j), float(c), 0.0), 2)
        for j in range(stages)
        for c, cid in enumerate(carriers)
    ]


def write_raw(path: Path, records: list[DecisionPointRecord], **options) -> Path:
    """An MCAP file written with the mcap library's own options (chunking, compression, chunk size)."""
    store = msgs.typestore()
    msgdef, _ = store.generate_msgdef(msgs.DECISION_POINT_TYPE, ros_version=2)
    with path.open("wb") as stream:
        writer = Writer(stream, **options)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(msgs.DECISION_POINT_TYPE, "ros2msg", msgdef.encode())
        channels: dict[str, int] = {}
        for r in records:
            topic = msgs.decision_point_topic(r.carrier_id)
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, "cdr", schema)
            raw = bytes(store.serialize_cdr(msgs.point_message(r), msgs.DECISION_POINT_TYPE))
            writer.add_message(channels[topic], r.stamp_ns, raw, r.stamp_ns)
        writer.finish()
    return path


def salvaged(path: Path) -> list[DecisionPointRecord] | None:
    """The salvaged records, or None when salvage reports (in one line) that nothing usable is left."""
    try:
        read = load_decision_points(path, allow_partial=True)
    except RecordingError as exc:
        assert "\n" not in str(exc)
        return None
    assert read.damage is None or "\n" not in read.damage
    return read.records


@pytest.mark.parametrize(
    "options",
    [
        {"compression": CompressionType.NONE, "chunk_size": 64 * 1024},  # what io.bags writes
        {"compression": CompressionType.NONE, "chunk_size": 1024},  # many small chunks
        {"compression": CompressionType.NONE, "use_chunking": False},  # rosbag2's fastwrite profile
        {"compression": CompressionType.ZSTD, "chunk_size": 1024},
        {"compression": CompressionType.LZ4, "chunk_size": 1024},
    ],
    ids=["one-chunk", "small-chunks", "unchunked", "zstd", "lz4"],
)
def test_every_cut_gives_a_clean_prefix(tmp_path, options):
    records = points(12)
    whole = write_raw(tmp_path / "whole.mcap", records, **options)
    data = whole.read_bytes()
    assert load_decision_points(whole).records == records
    cut = tmp_path / "cut.mcap"
    kept_before = 0
    for size in range(9, len(data), 23):
        cut.write_bytes(data[:size])
        got = salvaged(cut)
        if got is None:
            continue
        assert got == records[: len(got)], size  # nothing invented, nothing reordered
        assert len(got) >= kept_before  # more bytes never salvage less
        kept_before = len(got)
    assert kept_before == len(records)  # a file cut inside its summary section keeps every message
    if options.get("compression") == CompressionType.NONE and options.get("use_chunking", True):
        # an uncompressed chunk cut in its middle still yields its complete messages
        start, end = chunk_spans(whole)[-1]
        cut.write_bytes(data[: (start + end) // 2])
        assert 0 < len(salvaged(cut) or []) < len(records)


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """(start, end) byte offsets of the file's chunks, from its summary."""
    with path.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes]


def test_cut_compressed_chunk_is_skipped_and_said(tmp_path):
    records = points(12)
    path = write_raw(tmp_path / "z.mcap", records, compression=CompressionType.ZSTD)
    ((start, end),) = chunk_spans(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: (start + end) // 2])
    with pytest.raises(RecordingError, match="no decision-point topics") as exc:
        load_decision_points(cut, allow_partial=True)
    assert "truncated zstd chunk skipped" in str(exc.value)


def test_bad_checksum_chunk_skipped_others_kept(tmp_path):
    records = points(40)
    path = write_raw(tmp_path / "p.mcap", records, compression=CompressionType.NONE, chunk_size=2048)
    spans = chunk_spans(path)
    assert len(spans) > 2
    _start, end = spans[len(spans) // 2]
    data = bytearray(path.read_bytes())
    data[end - 12 : end - 8] = b"\xee\xee\xee\xee"  # inside the last message of a middle chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError):
        load_decision_points(bad)
    read = load_decision_points(bad, allow_partial=True)
    assert read.damage and "bad checksum" in read.damage
    assert 0 < len(read.records) < len(records)
    assert all(r in records for r in read.records)


def test_written_recording_cut_keeps_a_prefix(tmp_path):
    """The files io.bags writes (metadata record, channel metadata, summary) salvage the same way."""
    records = points(30)
    data = write_decision_points(tmp_path / "w.mcap", records).read_bytes()
    cut = tmp_path / "cut.mcap"
    for fraction in (0.3, 0.6, 0.9, 0.99):
        cut.write_bytes(data[: int(len(data) * fraction)])
        got = salvaged(cut) or []
        assert got == records[: len(got)]
    assert len(got) == len(records)


def test_not_an_mcap_file(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"\x89MCAQ0\r\n" + bytes(100))
    with pytest.raises(RecordingError, match="not an MCAP file") as exc:
        load_decision_points(bad, allow_partial=True)
    assert "\n" not in str(exc.value)
