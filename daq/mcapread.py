"""Recordings read back message by message: the one iterator behind every replay (`ambguard replay`,
`ambguard monitor --replay`, `ambguard daq --source replay`).

A recording is one .mcap file, a run folder of rotated files (`recording_files`: name order, which is
the recorder's file order; unfinished `.mcap.active` files included), or a recovered or truncated file.
`Reader` streams the files a chunk at a time past damaged chunks (daq.recording.iter_messages), passes
over the types it was not asked for before decoding them, decodes the others strictly (bus.codec: a
payload that fails is counted, never raised) and, for sample blocks, hands their samples over as a
read-only (channels, samples) array on the payload's bytes (no copy out of the protobuf container). An
optional source-time span keeps the messages that overlap it. What was passed over, rejected or damaged
is counted on the reader, and the first file's embedded metadata and rig.yaml are kept.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bus import ambguard_pb2 as pb
from bus import codec
from daq import recording

BLOCK_TYPES = codec.BLOCK_TYPES
SAMPLED_TYPES = (pb.FrameBlock, pb.TruthBlock)  # blocks on the rig clock that place log-time-only messages in a span


class RecordingError(ValueError):
    """A path that holds no recording to read, said in one line."""


def recording_files(path: str | Path) -> list[Path]:
    """The files of a recording: one file, or a run folder's rotated files in name order (their names
    carry the file index), unfinished `.mcap.active` ones included. NotARecording for a file that is no
    MCAP recording, RecordingError for a folder without any."""
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and (f.name.endswith(recording.DONE_SUFFIX)
                                                                   or f.name.endswith(recording.ACTIVE_SUFFIX)))
        if not files:
            runs = sorted(d.name for d in p.iterdir() if d.is_dir() and any(d.glob("*.mcap*")))
            hint = f"; it holds run folders {', '.join(runs[:5])}: give one of them" if runs else ""
            raise RecordingError(f"{p}: no .mcap files in this folder{hint}")
        for f in files:
            recording.check_recording(f)
        return files
    recording.check_recording(p)
    return [p]


def type_of(msg) -> type:
    """The bus message type of a message or of a light block (codec.Block)."""
    return msg.msg_type if isinstance(msg, codec.Block) else type(msg)


def source_time_of(msg) -> float | None:
    """The rig-clock time of a message (an ack's controller time); None for Health (its own clock)."""
    if isinstance(msg, pb.Health):
        return None
    if isinstance(msg, pb.CommandAck):
        return msg.controller_time_s
    return msg.header.source_time_s


def end_time_of(msg) -> float | None:
    """The rig-clock time a message's data end at: a block's last sample + 1/fs, else its time."""
    t = source_time_of(msg)
    if t is not None and (isinstance(msg, (*BLOCK_TYPES, codec.Block))):
        return t + msg.n_samples / msg.sample_rate_hz
    return t


@dataclass(slots=True)
class Message:
    topic: str
    msg: object                        # the protobuf message; with light_blocks, a block is a codec.Block
    log_ns: int
    samples: np.ndarray | None = None  # a block's samples, (channels, samples) float32, read-only


@dataclass
class Reader:
    """Decoded messages of a recording's `files`, in file order.

    `types`: the bus message types to decode (None: all); records of other types (and of schemas that
    are no bus type) are passed over undecoded and counted in `passed`. `rig_id`: only topics of this rig
    (`ambguard/<rig>/...`; others counted in `other_rig`); with `own_rig` and no `rig_id`, the rig of the
    first file's `ambguard` metadata. `span` (source seconds, either end open): messages whose data
    overlap it; a message without a source time (Health) is placed on the rig clock by the log time of
    the latest block before it (kept while no block has come). `on_file(path, salvage)` is called after
    each file. `light_blocks`: sample blocks come as codec.Block (their fields, no protobuf message built:
    for readers that need only the fields and the samples; `type_of` gives the type).
    """

    files: list[Path]
    types: tuple[type, ...] | None = None
    rig_id: str | None = None
    own_rig: bool = False
    span: tuple[float | None, float | None] = (None, None)
    on_file: Callable[[Path, recording.Salvage], None] | None = None
    light_blocks: bool = False
    decode_errors: int = 0
    other_rig: int = 0
    out_of_span: int = 0
    passed: dict[str, int] = field(default_factory=dict)   # schema name -> records passed over undecoded
    damage: list[str] = field(default_factory=list)        # "file: what was wrong", per damaged file
    salvages: list[recording.Salvage] = field(default_factory=list)  # per file read so far (the last one: now)
    info: dict = field(default_factory=dict)   # the first file's `ambguard` metadata
    rig_yaml: str | None = None                # the first file's embedded rig.yaml
    finished: bool = False                     # every file was read to its end (not stopped early)
    _seen_embedded: bool = False

    def __post_init__(self) -> None:
        self.files = [Path(f) for f in ([self.files] if isinstance(self.files, (str, Path)) else self.files)]
        t_from, t_to = self.span
        if t_from is not None and t_to is not None and t_to < t_from:
            raise RecordingError(f"span ends at {t_to} s, before it starts ({t_from} s)")

    def __iter__(self) -> Iterator[Message]:
        """One pass over the files; the counts, damage and salvages are this pass's."""
        self.finished = False
        self.decode_errors = self.other_rig = self.out_of_span = 0
        self.passed, self.damage, self.salvages = {}, [], []
        want = None if self.types is None else frozenset(self.types)
        t_from, t_to = self.span
        spanned = t_from is not None or t_to is not None
        offset_ns: int | None = None   # log time minus source end time of the latest block
        for path in self.files:
            salv = recording.Salvage()
            self.salvages.append(salv)
            prefix = None
            for topic, mt, rec in recording.iter_messages(path, salv):
                if not self._seen_embedded:  # metadata and attachments come before the first message
                    self._embedded(salv)
                if prefix is None and self.rig_id is not None:
                    prefix = f"ambguard/{self.rig_id}/"
                if mt is None or (want is not None and mt not in want):
                    name = salv.schemas[salv.channels[rec.channel_id].schema_id].name
                    self.passed[name] = self.passed.get(name, 0) + 1
                    continue
                if prefix is not None and not topic.startswith(prefix):
                    self.other_rig += 1
                    continue
                samples = None
                try:
                    if mt in BLOCK_TYPES:
                        msg, samples = codec.decode_block(mt, rec.data)
                        if not self.light_blocks:
                            msg = msg.message()
                    else:
                        msg = codec.decode(mt, rec.data)
                except codec.DecodeError:
                    self.decode_errors += 1
                    continue
                if spanned:
                    t = source_time_of(msg)
                    if t is None:
                        if offset_ns is not None:
                            ts = (rec.log_time - offset_ns) / 1e9
                            if (t_from is not None and ts < t_from) or (t_to is not None and ts > t_to):
                                self.out_of_span += 1
                                continue
                    else:
                        t_end = end_time_of(msg)
                        if mt in SAMPLED_TYPES:
                            offset_ns = rec.log_time - int(round(t_end * 1e9))
                        if (t_from is not None and t_end < t_from) or (t_to is not None and t > t_to):
                            self.out_of_span += 1
                            continue
                yield Message(topic, msg, int(rec.log_time), samples)
            if not self._seen_embedded:
                self._embedded(salv)
            if salv.damaged:
                self.damage.append(f"{path.name}: {salv.damage}")
            if self.on_file is not None:
                self.on_file(path, salv)
        self.finished = True

    def _embedded(self, salv: recording.Salvage) -> None:
        self._seen_embedded = True
        self.info = next((dict(m.metadata) for m in salv.metadata if m.name == recording.META_INFO), {})
        self.rig_yaml = next((a.data.decode("utf-8", errors="replace") for a in salv.attachments
                              if a.name == recording.ATTACH_RIG), None)
        if self.rig_id is None and self.own_rig and self.info.get("rig_id"):
            self.rig_id = self.info["rig_id"]
