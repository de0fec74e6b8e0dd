"""MCAP recordings: the file layout (topics, protobuf schemas, embedded rig/calibration/versions),
a rotating writer that loses at most one flush interval when killed, retention, salvage of a file
whose writer died, and the summary that `ambguard info` prints.

Layout of a recording (see README.md, "Recordings"):
- one MCAP channel per bus key expression (topic = the Zenoh key, e.g. `ambguard/paper-rig/raw`),
  message encoding `protobuf`, schema `ambguard.v1.<Type>` holding the FileDescriptorSet, so the
  file decodes without our code (Foxglove, mcap CLI, Rerun);
- metadata `ambguard` (software, schema and library versions, rig id and kind, file index, start
  time), `ambguard.calibration` (the calibration as JSON) at the start of the file, outside any
  chunk, so a salvaged file keeps them; `ambguard.contents` (counts, contact events) at the end;
- attachments `rig.yaml`, `calibration.json`, `ambguard.proto`: a replay needs nothing else.

A file in progress is `<name>.mcap.active`; it is renamed to `<name>.mcap` once finished.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import logging
import os
import stat
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import metadata as _md
from io import BytesIO
from pathlib import Path

import numpy as np
from google.protobuf.message import Message
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, ChunkIndex, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from bus import ambguard_pb2 as pb
from bus import codec
from bus.subscriber import SequenceTracker

log = logging.getLogger("daq.recording")

ACTIVE_SUFFIX = ".mcap.active"
DONE_SUFFIX = ".mcap"
META_INFO = "ambguard"
META_CALIBRATION = "ambguard.calibration"
META_CONTENTS = "ambguard.contents"
META_RECOVERED = "ambguard.recovered"
ATTACH_RIG = "rig.yaml"
ATTACH_CALIBRATION = "calibration.json"
ATTACH_PROTO = "ambguard.proto"
CONTACT_KINDS = frozenset({pb.EVENT_KIND_CONTACT_START, pb.EVENT_KIND_PERSISTENT_CONTACT_ALARM})
TYPES_BY_SCHEMA: dict[str, type[Message]] = {t.DESCRIPTOR.full_name: t for t in codec.MESSAGE_TYPES}


class RecorderError(RuntimeError):
    """The recorder cannot write (full disk, unwritable folder): fatal and loud."""


def _version(dist: str) -> str:
    try:
        return _md.version(dist)
    except _md.PackageNotFoundError:
        return "unknown"


# The installed distribution's version (the application package is above daq in the layers).
SOFTWARE_VERSION = _version("ambguard")


def software_versions() -> dict[str, str]:
    return {
        "ambguard_version": SOFTWARE_VERSION,
        "bus_schema_version": str(codec.SCHEMA_VERSION),
        "proto_package": pb.DESCRIPTOR.package,
        "protobuf_version": _version("protobuf"),
        "mcap_version": _version("mcap"),
        "zenoh_version": _version("eclipse-zenoh"),
    }


def _proto_text() -> str:
    p = Path(codec.__file__).with_name("ambguard.proto")
    return p.read_text(encoding="utf-8") if p.exists() else ""


def _utc_stamp(t_s: float) -> str:
    return _dt.datetime.fromtimestamp(t_s, _dt.UTC).strftime("%Y%m%dT%H%M%S")


def _loud(e: OSError, what: str) -> RecorderError:
    hint = {errno.ENOSPC: "disk full", errno.EACCES: "permission denied", errno.EROFS: "read-only",
            errno.EDQUOT: "quota exceeded"}.get(e.errno or 0, e.strerror or str(e))
    return RecorderError(f"cannot {what}: {hint} ({e})")


# ---------------------------------------------------------------------------------------------
# writing


@dataclass
class Embedded:
    """What every file of a recording carries so that a replay needs nothing else."""

    rig_id: str
    rig_kind: str
    rig_yaml: str
    calibration_json: str


class McapFile:
    """One MCAP file being written: schemas/channels registered on first use, flushed (chunk
    closed, OS buffer written, fsync) by `flush()`. Stats for the end-of-file summary."""

    def __init__(self, path: Path, embedded: Embedded, file_index: int, chunk_size: int):
        self.path = path
        self.opened_s = time.time()
        try:
            self._fh = open(path, "xb")  # noqa: SIM115 - closed in finish()
        except OSError as e:
            raise _loud(e, f"create {path}") from None
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._schemas: dict[type[Message], int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        self.contact_events = 0
        self.counts: dict[str, int] = {}
        self.first_ns = 0
        self.last_ns = 0
        try:
            self._w.start(profile="", library=f"ambguard-record/{SOFTWARE_VERSION}")
            now_ns = time.time_ns()
            self._w.add_metadata(META_INFO, {
                **software_versions(), "rig_id": embedded.rig_id, "rig_kind": embedded.rig_kind,
                "file_index": str(file_index), "started_utc": _utc_stamp(self.opened_s),
                "file_name": path.name.removesuffix(ACTIVE_SUFFIX) + DONE_SUFFIX})
            self._w.add_metadata(META_CALIBRATION, {"json": embedded.calibration_json})
            self._w.add_attachment(now_ns, now_ns, ATTACH_RIG, "application/yaml",
                                   embedded.rig_yaml.encode("utf-8"))
            self._w.add_attachment(now_ns, now_ns, ATTACH_CALIBRATION, "application/json",
                                   embedded.calibration_json.encode("utf-8"))
            self._w.add_attachment(now_ns, now_ns, ATTACH_PROTO, "text/plain", _proto_text().encode("utf-8"))
            self.flush()
        except OSError as e:
            raise _loud(e, f"write {path}") from None

    def _channel(self, topic: str, msg_type: type[Message]) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(msg_type)
            if sid is None:
                sid = self._schemas[msg_type] = self._w.register_schema(
                    msg_type.DESCRIPTOR.full_name, "protobuf",
                    build_file_descriptor_set(msg_type).SerializeToString())
            cid = self._channels[topic] = self._w.register_channel(topic, "protobuf", sid)
        return cid

    def write(self, topic: str, msg_type: type[Message], payload: bytes, log_time_ns: int,
              publish_time_ns: int, sequence: int) -> None:
        try:
            cid = self._channel(topic, msg_type)
            self._w.add_message(cid, log_time_ns, payload, publish_time_ns, sequence & 0xFFFFFFFF)
        except OSError as e:
            raise _loud(e, f"write {self.path}") from None
        if not self.messages:
            self.first_ns = log_time_ns
        self.last_ns = max(self.last_ns, log_time_ns)
        self.messages += 1
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def flush(self, fsync: bool = True) -> None:
        """Close the chunk in progress and hand everything to the OS (a killed process loses nothing
        of it); with `fsync`, wait until it is on the disk too (RotatingRecorder leaves that to _Syncer)."""
        try:
            self._w.flush()
            if fsync:
                os.fsync(self._fh.fileno())
        except OSError as e:
            raise _loud(e, f"write {self.path}") from None

    def fileno(self) -> int:
        return self._fh.fileno()

    @property
    def size_bytes(self) -> int:
        return self._fh.tell()

    def finish(self, end_reason: str) -> Path:
        """Write the contents summary and the MCAP summary section, close, rename to `.mcap`."""
        done = self.path.with_name(self.path.name.removesuffix(ACTIVE_SUFFIX) + DONE_SUFFIX)
        try:
            self._w.add_metadata(META_CONTENTS, {
                "messages": str(self.messages), "contact_events": str(self.contact_events),
                "counts": json.dumps(self.counts), "first_log_time_ns": str(self.first_ns),
                "last_log_time_ns": str(self.last_ns), "end_reason": end_reason})
            self._w.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            os.replace(self.path, done)
        except OSError as e:
            raise _loud(e, f"finish {self.path}") from None
        return done


@dataclass
class RecFile:
    path: Path
    size_bytes: int
    mtime_s: float
    contact: bool


def plan_retention(files: list[RecFile], max_total_bytes: int | None, max_age_s: float | None,
                   now_s: float) -> list[Path]:
    """Which finished files to delete, oldest first, so the total stays within `max_total_bytes`
    and none is older than `max_age_s`. Files holding a contact event are never deleted (they
    still count toward the total). Pure."""
    total = sum(f.size_bytes for f in files)
    out = []
    for f in sorted(files, key=lambda f: f.mtime_s):
        if f.contact:
            continue
        too_old = max_age_s is not None and now_s - f.mtime_s > max_age_s
        too_big = max_total_bytes is not None and total > max_total_bytes
        if too_old or too_big:
            out.append(f.path)
            total -= f.size_bytes
    return out


def file_holds_contact(path: Path) -> bool:
    """From the file's `ambguard.contents` metadata; an unreadable or unsummarised file counts as
    holding contact (retention must never guess a file away)."""
    try:
        with open(path, "rb") as fh:
            for m in make_reader(fh).iter_metadata():
                if m.name == META_CONTENTS:
                    return int(m.metadata.get("contact_events", "1")) > 0
    except (McapError, OSError, ValueError, EOFError, AssertionError):
        pass
    return True


class _Syncer:
    """fsync of the file being written, in a thread of its own: the writer hands the OS a closed chunk
    and goes on (fsync took ~60 ms a time on this machine, at 14 MB/s of blocks); a kill loses nothing
    the OS has, a power cut what the disk had not got yet. A failure is kept for the writer to raise."""

    def __init__(self):
        self._cond = threading.Condition()
        self._job: tuple[int, Path] | None = None  # (descriptor, path) to sync next
        self._busy = False
        self._closed = False
        self.error: RecorderError | None = None
        self._thread = threading.Thread(target=self._run, name="record-fsync", daemon=True)
        self._thread.start()

    def request(self, fd: int, path: Path) -> None:
        with self._cond:
            self._job = (fd, path)
            self._cond.notify_all()

    def settle(self) -> None:
        """Until no fsync is asked for or running: before the descriptor is closed."""
        with self._cond:
            self._job = None
            while self._busy:
                self._cond.wait()

    def close(self) -> None:
        self.settle()
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(10.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._job is None and not self._closed:
                    self._cond.wait()
                if self._job is None:
                    return
                (fd, path), self._job, self._busy = self._job, None, True
            try:
                os.fsync(fd)
            except OSError as e:
                self.error = _loud(e, f"write {path}")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


class RotatingRecorder:
    """Writes messages into `<root>/<run>/<rig>-<utc>-<NNNN>.mcap.active`, rotating by size or
    time, flushing at least every `flush_interval_s` (the fsync of a flush in a thread of its own,
    _Syncer), applying retention over `root` after each rotation. Single-threaded: call from one
    writer thread. Raises RecorderError on I/O failure."""

    def __init__(self, root: Path, embedded: Embedded, *, rotate_bytes: int = 256 * 2**20,
                 rotate_s: float = 600.0, flush_interval_s: float = 0.5,
                 max_total_bytes: int | None = None, max_age_s: float | None = None,
                 chunk_size: int = 4 * 2**20, clock: Callable[[], float] = time.monotonic):
        self.root = Path(root)
        self.embedded = embedded
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.flush_interval_s = flush_interval_s
        self.max_total_bytes = max_total_bytes
        self.max_age_s = max_age_s
        self.chunk_size = chunk_size
        self.clock = clock
        self.run_dir = self.root / f"run-{_utc_stamp(time.time())}Z-{embedded.rig_id}"
        try:
            self.run_dir.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            self.run_dir = self.root / f"run-{_utc_stamp(time.time())}Z-{embedded.rig_id}-{os.getpid()}"
            self._mkdir()
        except OSError as e:
            raise _loud(e, f"create run folder {self.run_dir}") from None
        self.file_index = 0
        self.finished: list[Path] = []
        self.deleted: list[Path] = []
        self.totals: dict[str, int] = {"messages": 0, "files": 0, "contact_events": 0}
        self._contact_cache: dict[Path, bool] = {}
        self._file: McapFile | None = None
        self._opened_at = 0.0
        self._last_flush = 0.0
        self._unsized = 0  # payload bytes written since the file's size was last looked at
        self._open()
        self._syncer = _Syncer()

    def _mkdir(self) -> None:
        try:
            self.run_dir.mkdir(parents=True, exist_ok=False)
        except OSError as e:
            raise _loud(e, f"create run folder {self.run_dir}") from None

    def _open(self) -> None:
        self.file_index += 1
        name = f"{self.embedded.rig_id}-{_utc_stamp(time.time())}-{self.file_index:04d}{ACTIVE_SUFFIX}"
        self._file = McapFile(self.run_dir / name, self.embedded, self.file_index, self.chunk_size)
        self._opened_at = self._last_flush = self.clock()
        self._unsized = 0
        self.totals["files"] += 1

    @property
    def current(self) -> McapFile | None:
        return self._file

    def write(self, topic: str, msg: Message, payload: bytes, log_time_ns: int) -> None:
        f = self._file
        assert f is not None, "recorder closed"
        h = msg.header
        f.write(topic, type(msg), payload, log_time_ns, max(h.wall_time_ns, 0), h.sequence)  # MCAP: u64 ns
        self.totals["messages"] += 1
        self._unsized += len(payload)
        if type(msg) is pb.Event and msg.kind in CONTACT_KINDS:
            f.contact_events += 1
            self.totals["contact_events"] += 1
        self.tick()

    def tick(self) -> None:
        """Flush and rotate when due; call at least every few hundred ms even without data. The file's
        size is looked at (a seek on the file: ~25 us) once per 1/16 of rotate_bytes written, at most
        once per MB."""
        if self._syncer.error is not None:
            raise self._syncer.error
        now = self.clock()
        f = self._file
        if f is None:
            return
        if now - self._last_flush >= self.flush_interval_s:
            f.flush(fsync=False)
            self._syncer.request(f.fileno(), f.path)
            self._last_flush = now
        if not f.messages:
            return
        big = False
        if self._unsized >= min(self.rotate_bytes // 16, 2**20):
            self._unsized = 0
            big = f.size_bytes >= self.rotate_bytes
        if big or now - self._opened_at >= self.rotate_s:
            self.rotate()

    def rotate(self) -> None:
        self._finish("rotated")
        self._open()
        self.apply_retention()

    def _finish(self, reason: str) -> None:
        if self._file is not None:
            self._syncer.settle()  # no fsync of a descriptor about to be closed
            if self._syncer.error is not None:
                raise self._syncer.error
            done = self._file.finish(reason)
            if self._file.messages == 0 and self.finished:
                # an empty tail opened by the last rotation: no data, nothing to keep
                done.unlink(missing_ok=True)
                self._file = None
                return
            self._contact_cache[done] = self._file.contact_events > 0
            self.finished.append(done)
            self._file = None

    def close(self, reason: str = "stopped") -> None:
        try:
            self._finish(reason)
        finally:
            self._syncer.close()
        self.apply_retention()

    def apply_retention(self) -> list[Path]:
        if self.max_total_bytes is None and self.max_age_s is None:
            return []
        files = []
        for p in self.root.glob(f"*/*{DONE_SUFFIX}"):
            try:
                st = p.stat()
            except OSError:
                continue
            contact = self._contact_cache.get(p)
            if contact is None:
                contact = self._contact_cache[p] = file_holds_contact(p)
            files.append(RecFile(p, st.st_size, st.st_mtime, contact))
        doomed = plan_retention(files, self.max_total_bytes, self.max_age_s, time.time())
        for p in doomed:
            try:
                p.unlink()
                self.deleted.append(p)
                log.info("retention: deleted %s", p)
            except OSError as e:
                log.warning("retention: cannot delete %s: %s", p, e)
        protected = sum(f.size_bytes for f in files if f.contact)
        if self.max_total_bytes is not None and protected > self.max_total_bytes:
            log.warning("retention: files holding contact events alone take %d bytes, over the %d limit; "
                        "they are kept", protected, self.max_total_bytes)
        return doomed


# ---------------------------------------------------------------------------------------------
# reading (tolerant of a writer that died)


class NotARecording(ValueError):
    """The path is not an MCAP recording at all (not a regular file, empty, another format)."""


MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_LIMIT = 256 * 2**20  # bytes of one record we will load: far above a 4 MiB chunk, far below RAM
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)


@dataclass
class Salvage:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[McapMessage] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    complete: bool = False        # the footer was reached
    error: str | None = None      # what stopped the read, if anything
    skipped: list[dict] = field(default_factory=list)  # damaged stretches skipped: offset, bytes, reason
    orphans: int = 0              # messages whose channel or schema was lost to damage

    @property
    def damaged(self) -> bool:
        return not self.complete or bool(self.skipped) or bool(self.orphans)

    @property
    def damage(self) -> str | None:
        """One line on what is wrong, or None for an intact file."""
        parts = []
        if self.skipped:
            n = sum(d["bytes"] for d in self.skipped)
            parts.append(f"{len(self.skipped)} damaged stretch(es) skipped ({n} bytes, first at offset "
                         f"{self.skipped[0]['offset']}: {self.skipped[0]['reason']})")
        if self.orphans:
            parts.append(f"{self.orphans} messages whose channel definition was lost")
        if not self.complete:
            parts.append(f"stopped before the end: {self.error or 'no footer'}")
        return "; ".join(parts) or None


def check_recording(path: str | Path) -> int:
    """The size of `path` if it can be an MCAP recording; NotARecording saying why not. Never
    opens anything but a regular file (a FIFO would block, a device never end)."""
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as e:
        raise NotARecording(f"{p}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise NotARecording(f"{p}: not a regular file (a folder, FIFO or device), not an MCAP recording")
    if st.st_size == 0:
        raise NotARecording(f"{p}: empty file, not an MCAP recording")
    with open(p, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise NotARecording(f"{p}: not an MCAP recording (starts with {head!r}, MCAP files with {MCAP_MAGIC!r})")
    return st.st_size


def _read_summary(fh, size: int, out: Salvage) -> list[int]:
    """Start offsets of the chunks, from the summary's chunk indexes when footer and summary are
    intact (a finished file), [] otherwise: used to find the next chunk after damage. The
    summary's schemas and channels go into `out` at once, so that messages after a damaged chunk
    that defined their channel are still read."""
    try:
        if size < 2 * len(MCAP_MAGIC) + 29:
            return []
        fh.seek(size - len(MCAP_MAGIC) - 29)
        tail = fh.read(29 + len(MCAP_MAGIC))
        if tail[29:] != MCAP_MAGIC or tail[0] != Opcode.FOOTER:
            return []
        summary_start = struct.unpack_from("<Q", tail, 9)[0]
        if not 0 < summary_start < size:
            return []
        fh.seek(summary_start)
        data = fh.read(size - len(MCAP_MAGIC) - 29 - summary_start)
        starts, i = [], 0
        while i + 9 <= len(data):
            op, n = data[i], struct.unpack_from("<Q", data, i + 1)[0]
            if i + 9 + n > len(data):
                break
            stream = ReadDataStream(BytesIO(data[i + 9:i + 9 + n]))
            if op == Opcode.CHUNK_INDEX:
                starts.append(ChunkIndex.read(stream).chunk_start_offset)
            elif op == Opcode.SCHEMA:
                sc = Schema.read(stream)
                out.schemas.setdefault(sc.id, sc)
            elif op == Opcode.CHANNEL:
                ch = Channel.read(stream)
                out.channels.setdefault(ch.id, ch)
            i += 9 + n
        return sorted(starts)
    except Exception:  # a damaged summary: no index, the scan below still works
        return []


def _plausible_chunk(buf: bytes, i: int, size_left: int) -> bool:
    """Does a chunk record start at buf[i]? Opcode, a length that fits, a known compression."""
    if i + 9 + 36 > len(buf) or buf[i] != Opcode.CHUNK:
        return False
    n = struct.unpack_from("<Q", buf, i + 1)[0]
    if not 36 < n <= min(size_left - 9, _RECORD_LIMIT):
        return False
    start, end = struct.unpack_from("<QQ", buf, i + 9)
    clen = struct.unpack_from("<I", buf, i + 9 + 28)[0]
    if start > end or clen > 4 or i + 9 + 32 + clen > len(buf):
        return False
    return buf[i + 9 + 32:i + 9 + 32 + clen] in (b"", b"zstd", b"lz4")


def _next_chunk(fh, pos: int, size: int, index: list[int]) -> int | None:
    """Where reading can go on after damage at `pos`: the next indexed chunk, else the next
    offset that looks like a chunk record (its CRC then decides)."""
    later = [c for c in index if c > pos]
    if later:
        return later[0]
    block = 1 << 20
    at = pos + 1
    while at < size:
        fh.seek(at)
        buf = fh.read(block + 64)
        i = buf.find(bytes([Opcode.CHUNK]))
        while 0 <= i < min(block, len(buf)):
            if _plausible_chunk(buf, i, size - (at + i)):
                return at + i
            i = buf.find(bytes([Opcode.CHUNK]), i + 1)
        at += block
    return None


def _parse(op: int, content: bytes):
    stream = ReadDataStream(BytesIO(content))
    if op == Opcode.SCHEMA:
        return Schema.read(stream)
    if op == Opcode.CHANNEL:
        return Channel.read(stream)
    if op == Opcode.MESSAGE:
        return McapMessage.read(stream, len(content))
    if op == Opcode.CHUNK:
        return Chunk.read(stream)
    if op == Opcode.METADATA:
        return Metadata.read(stream)
    if op == Opcode.ATTACHMENT:
        return Attachment.read(stream)
    return None  # index, statistics, header, data end, footer: nothing a reader of ours needs


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q").unpack_from
_zstd = threading.local()


def _open_chunk(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed and CRC-checked as mcap's breakup_chunk does (a compression it does
    not name is taken as none), with one zstd context per thread."""
    data = chunk.data
    if chunk.compression == "zstd":
        dec = getattr(_zstd, "d", None)
        if dec is None:
            import zstandard

            dec = _zstd.d = zstandard.ZstdDecompressor()
        data = dec.decompress(data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(data)
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return data


def _chunk_records(chunk: Chunk) -> list:
    """The records of a chunk (messages, schemas, channels; others passed over) as mcap's breakup_chunk
    reads them, a message's header in one struct read (a third of breakup_chunk's time)."""
    data = _open_chunk(chunk)
    out, pos, n = [], 0, len(data)
    while pos < n:
        op = data[pos]
        length = _U64(data, pos + 1)[0]
        body = pos + 9
        if op == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
            out.append(McapMessage(channel_id=channel_id, log_time=log_time, data=data[body + 22:body + length],
                                   publish_time=publish_time, sequence=sequence))
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(_parse(op, data[body:body + length]))
        pos = body + length
    return out


def stream_tolerant(path: str | Path, out: Salvage) -> Iterator[McapMessage]:
    """Yield the message records in file order, chunk by chunk (CRCs checked), filling `out` with
    schemas, channels, metadata and attachments as they come. A damaged chunk (bad CRC, torn
    compression, a broken record length) is skipped and noted in `out.skipped`, and reading goes
    on at the next chunk (from the summary's index when the file has one, else found by a scan);
    a torn tail ends the read (`out.error`). `out.complete` says the footer was reached. Memory
    stays bounded by one record. NotARecording before anything is read if `path` is no MCAP file.
    """
    size = check_recording(path)
    with open(path, "rb") as fh:
        index = _read_summary(fh, size, out)
        pos = len(MCAP_MAGIC)
        while pos < size:
            fh.seek(pos)
            head = fh.read(9)
            if len(head) < 9:
                out.error = f"truncated at offset {pos} (a record header cut short)"
                return
            op, n = head[0], struct.unpack_from("<Q", head, 1)[0]
            if op not in _KNOWN_OPCODES or n > _RECORD_LIMIT or pos + 9 + n > size:
                nxt = _next_chunk(fh, pos, size, index)
                why = (f"unknown record opcode 0x{op:02x}" if op not in _KNOWN_OPCODES
                       else f"record of {n} bytes runs past the end of the file")
                if nxt is None:
                    out.error = f"truncated or unreadable from offset {pos} ({why})"
                    return
                out.skipped.append({"offset": pos, "bytes": nxt - pos, "reason": why})
                pos = nxt
                continue
            content = fh.read(n)
            try:
                rec = _parse(op, content)
                records = _chunk_records(rec) if isinstance(rec, Chunk) else [rec]
            except Exception as e:  # CRC, zstd, struct or UTF-8 errors: this record is damage
                out.skipped.append({"offset": pos, "bytes": 9 + n,
                                    "reason": f"{'chunk' if op == Opcode.CHUNK else f'record 0x{op:02x}'}: "
                                              f"{type(e).__name__}: {e}"[:300]})
                pos += 9 + n
                continue
            pos += 9 + n
            for r in records:
                if isinstance(r, McapMessage):
                    if r.channel_id in out.channels and out.channels[r.channel_id].schema_id in out.schemas:
                        yield r
                    else:
                        out.orphans += 1
                elif isinstance(r, Schema):
                    out.schemas[r.id] = r
                elif isinstance(r, Channel):
                    out.channels[r.id] = r
                elif isinstance(r, Metadata):
                    out.metadata.append(r)
                elif isinstance(r, Attachment):
                    out.attachments.append(r)
            if op == Opcode.FOOTER:
                out.complete = True
                return
        out.error = "no footer (the writer did not finish the file)"


def read_tolerant(path: str | Path, on_message: Callable[[McapMessage, Channel, Schema], None] | None = None,
                  keep_messages: bool = True) -> Salvage:
    """Read records in file order (chunk by chunk, CRCs checked), past damaged chunks, to the end
    or a torn tail (see `stream_tolerant`)."""
    out = Salvage()
    for rec in stream_tolerant(path, out):
        if keep_messages:
            out.messages.append(rec)
        if on_message is not None:
            ch = out.channels[rec.channel_id]
            on_message(rec, ch, out.schemas[ch.schema_id])
    return out


def recover(src: str | Path, dst: str | Path) -> dict:
    """Rewrite what is readable of `src` as a valid, finished MCAP at `dst`: every intact chunk,
    damaged ones skipped (listed in the report and in the `ambguard.recovered` metadata), up to
    a torn tail. NotARecording if `src` is no MCAP file at all.

    Two passes so that memory stays bounded: the first collects schemas, channels, metadata and
    attachments (which a writer may have put after the messages), the second copies the messages."""
    s = read_tolerant(src, keep_messages=False)
    if not s.schemas and not s.metadata:
        raise RecorderError(f"{src}: nothing recoverable ({s.damage})")
    dst = Path(dst)
    with open(dst, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"ambguard-recover/{SOFTWARE_VERSION}")
        for m in s.metadata:
            if m.name != META_CONTENTS:
                w.add_metadata(m.name, dict(m.metadata))
        for a in s.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        sid = {old: w.register_schema(sc.name, sc.encoding, sc.data) for old, sc in s.schemas.items()}
        cid = {old: w.register_channel(ch.topic, ch.message_encoding, sid[ch.schema_id], dict(ch.metadata))
               for old, ch in s.channels.items() if ch.schema_id in sid}
        counts: dict[str, int] = {}
        contact = 0
        n_messages, first, last = 0, None, 0
        for m in stream_tolerant(src, Salvage(schemas=dict(s.schemas), channels=dict(s.channels))):
            n_messages += 1
            first = m.log_time if first is None else min(first, m.log_time)
            last = max(last, m.log_time)
            if m.channel_id not in cid:
                continue
            w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
            ch = s.channels[m.channel_id]
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            if s.schemas[ch.schema_id].name == pb.Event.DESCRIPTOR.full_name:
                ev = pb.Event()
                try:
                    ev.ParseFromString(m.data)
                    contact += ev.kind in CONTACT_KINDS
                except Exception:  # a message we cannot parse stays in the file, uncounted
                    pass
        first = first or 0
        report = {"source": str(src), "messages": n_messages, "complete": s.complete,
                  "stopped_by": s.error or "", "last_log_time_ns": last,
                  "skipped": s.skipped, "skipped_bytes": sum(d["bytes"] for d in s.skipped),
                  "orphan_messages": s.orphans}
        w.add_metadata(META_RECOVERED, {k: json.dumps(v) if isinstance(v, list) else str(v)
                                        for k, v in report.items()})
        w.add_metadata(META_CONTENTS, {
            "messages": str(n_messages), "contact_events": str(contact), "counts": json.dumps(counts),
            "first_log_time_ns": str(first), "last_log_time_ns": str(last), "end_reason": "recovered"})
        w.finish()
    return report


def embedded_of(path: str | Path) -> tuple[dict[str, str], str | None]:
    """The `ambguard` metadata and the embedded rig YAML of a recording (tolerant read)."""
    s = read_tolerant(path, keep_messages=False)
    info = next((dict(m.metadata) for m in s.metadata if m.name == META_INFO), {})
    rig = next((a.data.decode("utf-8", errors="replace") for a in s.attachments if a.name == ATTACH_RIG), None)
    return info, rig


def iter_messages(path: str | Path, out: Salvage | None = None) -> Iterator[tuple[str, type[Message] | None, McapMessage]]:
    """(topic, bus message type or None, record) in file order, streamed, past damaged chunks;
    pass `out` to learn afterwards what was damaged (`out.damaged`, `out.damage`)."""
    s = Salvage() if out is None else out
    for m in stream_tolerant(path, s):
        ch = s.channels[m.channel_id]
        yield ch.topic, TYPES_BY_SCHEMA.get(s.schemas[ch.schema_id].name), m


# ---------------------------------------------------------------------------------------------
# summary for `ambguard info`


def summarize(path: str | Path) -> dict:
    """Span, channels, counts, sequence gaps, producer restarts (with the time without data
    across each) and sensor faults of a recording, finished or not, damaged or not (`damage`,
    `skipped`). NotARecording if `path` is no MCAP file."""
    topics: dict[str, dict] = {}
    seq = SequenceTracker()
    dup: dict[str, int] = {}
    seen_last: dict[str, int] = {}
    last_log: dict[str, int] = {}
    restarts: list[dict] = []
    faults: dict[str, dict[str, int]] = {}
    src_span = [float("inf"), float("-inf")]
    decode_errors = 0

    def on_message(m: McapMessage, ch: Channel, sc: Schema):
        nonlocal decode_errors
        t = topics.setdefault(ch.topic, {"schema": sc.name, "encoding": ch.message_encoding, "messages": 0,
                                         "gaps": 0, "first_log_time_ns": m.log_time})
        t["messages"] += 1
        t["last_log_time_ns"] = m.log_time
        mt = TYPES_BY_SCHEMA.get(sc.name)
        if mt is None:
            return
        try:
            msg = codec.decode(mt, m.data)
        except codec.DecodeError:
            decode_errors += 1
            return
        h = msg.header
        stream = f"{ch.topic}|{h.producer}@{h.rig_id}"
        if seen_last.get(stream) == h.sequence:
            dup[ch.topic] = dup.get(ch.topic, 0) + 1
        seen_last[stream] = h.sequence
        expected = seq.expected.get(stream)
        t["gaps"] += seq.update(stream, h.sequence)
        if expected is not None and h.sequence < expected - 1:
            # the producer started over: its sequence says nothing of what was lost, the clock does
            t["restarts"] = t.get("restarts", 0) + 1
            restarts.append({"topic": ch.topic, "producer": h.producer, "from_sequence": expected - 1,
                             "to_sequence": h.sequence, "at_log_time_ns": m.log_time,
                             "silent_s": (m.log_time - last_log[stream]) / 1e9})
        last_log[stream] = m.log_time
        if mt in (pb.RawBlock, pb.FrameBlock, pb.TruthBlock):
            src_span[0] = min(src_span[0], h.source_time_s)
            src_span[1] = max(src_span[1], h.source_time_s + msg.n_samples / msg.sample_rate_hz)
        if mt is pb.FrameBlock:
            fm = np.asarray(msg.channel_faults, dtype=np.uint32)
            for i in np.flatnonzero(fm):
                per = faults.setdefault(msg.channel_names[i], {})
                for bit, name in ((codec.FAULT_OUT_OF_RANGE, "out_of_range"), (codec.FAULT_STUCK, "stuck"),
                                  (codec.FAULT_NAN, "nan"), (codec.FAULT_DROPOUT, "dropout")):
                    if fm[i] & bit:
                        per[name] = per.get(name, 0) + 1

    s = read_tolerant(path, on_message=on_message, keep_messages=False)
    first = min((t["first_log_time_ns"] for t in topics.values()), default=0)
    last = max((t.get("last_log_time_ns", 0) for t in topics.values()), default=0)
    for name, d in dup.items():
        topics[name]["duplicates"] = d
    return {
        "file": str(path),
        "complete": s.complete,
        "damaged": s.damaged,
        "damage": s.damage,
        "skipped": s.skipped,
        "restarts": restarts,
        "span": {"first_log_time_ns": first, "last_log_time_ns": last,
                 "duration_s": (last - first) / 1e9 if topics else 0.0,
                 "source_time_s": [src_span[0], src_span[1]] if src_span[0] <= src_span[1] else None},
        "topics": topics,
        "messages": sum(t["messages"] for t in topics.values()),
        "sequence_gaps": seq.total_gaps,
        "decode_errors": decode_errors,
        "sensor_faults": faults,
        "metadata": {m.name: dict(m.metadata) for m in s.metadata if m.name != META_CALIBRATION},
        "attachments": [{"name": a.name, "media_type": a.media_type, "bytes": len(a.data)} for a in s.attachments],
    }
