"""Damaged recordings: MCAP checksum verification, and salvage of a cut or corrupt MCAP/sqlite3 file.

MCAP files are scanned with the `mcap` library's stream reader (no index needed), chunk by
chunk: a chunk with a bad checksum or an undecodable compression is skipped, and the records of a
chunk cut by truncation are kept up to the last complete one. Nothing is invented: a message is
kept only if its record is complete and its CDR payload decodes as its channel's type.
"""

from __future__ import annotations

import sqlite3
import struct
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any

from marsupial_deploy_ros.io.errors import RecordingError, one_line
from marsupial_deploy_ros.io.files import FileError, read_bytes
from marsupial_deploy_ros.io.messages import typestore

if TYPE_CHECKING:
    from mcap.records import Chunk, McapRecord

__all__ = ["Row", "check_mcap_checksums", "salvage"]

Row = tuple[str, str, Any, int]  # topic, msgtype, rosbags message, log_time_ns

_MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_RECORDING_BYTES = 1 << 30  # a damaged recording is salvaged in memory: at most 1 GiB


def salvage(path: Path) -> tuple[list[Row], str]:
    """Readable messages of a damaged recording (log-time order) and a one-line description of the damage."""
    files = [path] if path.is_file() else sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    if not files:
        raise RecordingError(f"{path}: no storage file to salvage")
    rows: list[Row] = []
    notes: list[str] = []
    for file in files:
        got, note = _salvage_mcap(file) if file.suffix == ".mcap" else _salvage_sqlite(file)
        rows.extend(got)
        notes.append(note)
    rows.sort(key=lambda row: row[3])
    return rows, f"{path}: damaged recording, kept {len(rows)} readable message(s): " + "; ".join(notes)


def _deserialize(msgtype: str, raw: bytes) -> Any | None:
    store = typestore()
    if msgtype not in store.fielddefs:
        return None
    try:
        return store.deserialize_cdr(raw, msgtype)
    except Exception:  # a damaged payload: rosbags raises several types
        return None


# --------------------------------------------------------------------------- MCAP


def check_mcap_checksums(file: Path) -> None:
    """Raise RecordingError if a chunk of the MCAP file does not match its CRC (files are streamed)."""
    from mcap.stream_reader import CRCValidationError, StreamReader

    with file.open("rb") as stream:
        try:
            for _record in StreamReader(stream, validate_crcs=True, record_size_limit=None).records:
                pass
        except CRCValidationError as exc:
            raise RecordingError(f"{file}: damaged or unreadable recording ({exc})") from None
        except Exception:  # other damage (truncation, bad records) is reported by the reader proper
            return


def _salvage_mcap(file: Path) -> tuple[list[Row], str]:
    """Every complete, decodable message of an MCAP file, and what was wrong with the file."""
    from mcap.records import Channel, Message, Schema

    try:
        data = read_bytes(file, "recording", MAX_RECORDING_BYTES)
    except FileError as exc:
        raise RecordingError(str(exc)) from None
    if not data.startswith(_MCAP_MAGIC):
        raise RecordingError(f"{file}: not an MCAP file (bad magic)")
    records, problems = _mcap_records(data)
    schemas = {r.id: r.name for r in records if isinstance(r, Schema)}
    channels = {r.id: (r.topic, r.schema_id) for r in records if isinstance(r, Channel)}
    rows: list[Row] = []
    dropped = 0
    for record in records:
        if not isinstance(record, Message):
            continue
        topic, schema_id = channels.get(record.channel_id, ("", -1))
        msgtype = schemas.get(schema_id, "")
        msg = _deserialize(msgtype, record.data) if topic else None
        if msg is None:
            dropped += 1
            continue
        rows.append((topic, msgtype, msg, record.log_time))
    if dropped:
        problems.append(f"{dropped} undecodable message(s) dropped")
    return rows, f"{file.name}: " + (", ".join(problems) or "index damaged")


def _mcap_records(data: bytes) -> tuple[list[McapRecord], list[str]]:
    """The complete records of an MCAP file in file order (chunks opened), and what stopped the scan."""
    from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
    from mcap.records import Chunk, Footer
    from mcap.stream_reader import StreamReader

    stream = BytesIO(data)
    reader = StreamReader(stream, emit_chunks=True, record_size_limit=len(data))
    records: list[McapRecord] = []
    problems: list[str] = []
    end = len(_MCAP_MAGIC)  # offset just past the last complete top-level record
    try:
        for record in reader.records:
            end = stream.tell()
            if isinstance(record, Chunk):
                records.extend(_chunk_records(record, problems))
            else:
                records.append(record)
            if isinstance(record, Footer):
                break
    except (EndOfFile, RecordLengthLimitExceeded, struct.error):  # the file ends inside a record
        problems.append(f"truncated at byte {end}")
        records.extend(_cut_chunk_records(data[end:], problems))
    except (McapError, ValueError):
        problems.append(f"unreadable record at byte {end}")
    return records, problems


def _chunk_records(chunk: Chunk, problems: list[str]) -> list[McapRecord]:
    """The records of a complete chunk; none (and a note) if its checksum or compression fails."""
    from mcap.stream_reader import CRCValidationError, breakup_chunk

    try:
        return breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        problems.append("chunk with bad checksum skipped")
    except Exception:  # unsupported or corrupt compression: the decompressors raise their own types
        problems.append(f"undecodable {chunk.compression or 'uncompressed'} chunk skipped")
    return []


def _cut_chunk_records(tail: bytes, problems: list[str]) -> list[McapRecord]:
    """The complete records of an uncompressed chunk cut by the end of the file (tail: from its opcode)."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.opcode import Opcode
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    if len(tail) <= 9 or tail[0] != Opcode.CHUNK:
        return []
    try:
        chunk = Chunk.read(ReadDataStream(BytesIO(tail[9:])))  # the data field comes back short
    except (McapError, struct.error, UnicodeDecodeError):  # cut inside the chunk header
        return []
    if chunk.compression:
        problems.append(f"truncated {chunk.compression} chunk skipped")
        return []
    # The stream reader yields a record only once its full declared length was read, so the one cut
    # by the truncation ends the loop with an error instead of being returned short.
    inner = StreamReader(BytesIO(chunk.data), skip_magic=True, record_size_limit=len(chunk.data))
    records: list[McapRecord] = []
    try:
        records.extend(inner.records)
    except (McapError, struct.error, UnicodeDecodeError):
        pass
    return records


# --------------------------------------------------------------------------- sqlite3


def _salvage_sqlite(file: Path) -> tuple[list[Row], str]:
    """Rows of a damaged rosbag2 sqlite3 file until the first unreadable one."""
    rows: list[Row] = []
    problem = ""
    try:
        con = sqlite3.connect(f"file:{file}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise RecordingError(f"{file}: cannot open sqlite3 file ({one_line(exc)})") from None
    try:
        topics = {tid: (name, typ) for tid, name, typ in con.execute("SELECT id, name, type FROM topics")}
        cursor = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
        while True:
            try:
                row = cursor.fetchone()
            except sqlite3.Error as exc:
                problem = f"stopped at an unreadable row ({one_line(exc)})"
                break
            if row is None:
                break
            tid, stamp, raw = row
            if tid not in topics:
                continue
            topic, msgtype = topics[tid]
            msg = _deserialize(msgtype, bytes(raw))
            if msg is not None:
                rows.append((topic, msgtype, msg, int(stamp)))
    except sqlite3.Error as exc:
        problem = problem or f"unreadable ({one_line(exc)})"
    finally:
        con.close()
    if not rows and problem.startswith("unreadable"):
        raise RecordingError(f"{file}: damaged sqlite3 file, nothing readable ({problem})")
    return rows, f"{file.name}: " + (problem or "index damaged")
