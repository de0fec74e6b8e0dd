"""The UDP frame format of a real AMB controller's data port: encode and strict decode. Pure.

Layout (little-endian, documented in README.md, "UDP frame format"):

    offset size type    field
    0      4    bytes   magic b"AMBF"
    4      1    u8      version (1)
    5      1    u8      flags (bit 0: controller marks the samples invalid; other bits must be 0)
    6      2    u16     n_channels (the rig's raw channels, in bus.codec.RAW_CHANNELS order)
    8      4    u32     rig id hash: CRC-32 of the rig id in UTF-8
    12     8    u64     sequence (+1 per frame)
    20     8    f64     source time of the first sample, s (controller clock)
    28     8    f64     sample rate, Hz
    36     2    u16     n_samples per channel
    38     2    u16     reserved, 0
    40     4*C*N f32    samples, channel-major: sample k of channel c at 40 + 4*(c*N + k)
    end-4  4    u32     CRC-32 (zlib) of every byte before it
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"AMBF"
VERSION = 1
FLAG_INVALID = 0x01
_KNOWN_FLAGS = FLAG_INVALID
HEADER = struct.Struct("<4sBBHIQddHH")
HEADER_BYTES = HEADER.size  # 40
CRC_BYTES = 4
MAX_DATAGRAM_BYTES = 65_507  # IPv4 UDP payload limit


class FrameError(ValueError):
    """A datagram that is not a valid frame; the message says why (counted by the node)."""


def rig_hash(rig_id: str) -> int:
    return zlib.crc32(rig_id.encode("utf-8")) & 0xFFFFFFFF


@dataclass(frozen=True)
class UdpFrame:
    rig_hash: int
    sequence: int
    source_time_s: float
    sample_rate_hz: float
    data: np.ndarray  # (n_channels, n_samples) float32
    flags: int = 0

    @property
    def invalid(self) -> bool:
        return bool(self.flags & FLAG_INVALID)


def encode(frame: UdpFrame) -> bytes:
    data = np.ascontiguousarray(frame.data, dtype="<f4")
    if data.ndim != 2:
        raise ValueError(f"data must be (channels, samples), got {data.shape}")
    n_ch, n = data.shape
    head = HEADER.pack(MAGIC, VERSION, frame.flags, n_ch, frame.rig_hash, frame.sequence,
                       frame.source_time_s, frame.sample_rate_hz, n, 0)
    body = head + data.tobytes()
    out = body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)
    if len(out) > MAX_DATAGRAM_BYTES:
        raise ValueError(f"frame of {len(out)} bytes exceeds a UDP datagram ({MAX_DATAGRAM_BYTES})")
    return out


def decode(datagram: bytes | bytearray | memoryview, *, expect_rig_hash: int | None = None,
           expect_channels: int | None = None) -> UdpFrame:
    buf = memoryview(datagram)
    if len(buf) < HEADER_BYTES + CRC_BYTES:
        raise FrameError(f"short datagram: {len(buf)} bytes")
    magic, version, flags, n_ch, rh, seq, t0, rate, n, reserved = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise FrameError(f"bad magic {bytes(magic)!r}")
    if version != VERSION:
        raise FrameError(f"unsupported version {version} (this build reads {VERSION})")
    expected_len = HEADER_BYTES + 4 * n_ch * n + CRC_BYTES
    if len(buf) != expected_len:
        raise FrameError(f"length {len(buf)} != {expected_len} for {n_ch} channels x {n} samples")
    (crc,) = struct.unpack_from("<I", buf, len(buf) - CRC_BYTES)
    if zlib.crc32(buf[:-CRC_BYTES]) & 0xFFFFFFFF != crc:
        raise FrameError("CRC mismatch")
    if flags & ~_KNOWN_FLAGS:
        raise FrameError(f"unknown flag bits 0x{flags & ~_KNOWN_FLAGS:02x}")
    if reserved != 0:
        raise FrameError("reserved field is not 0")
    if n_ch == 0 or n == 0:
        raise FrameError(f"empty frame ({n_ch} channels x {n} samples)")
    if expect_channels is not None and n_ch != expect_channels:
        raise FrameError(f"{n_ch} channels, expected {expect_channels}")
    if expect_rig_hash is not None and rh != expect_rig_hash:
        raise FrameError(f"rig hash 0x{rh:08x} is not this rig's 0x{expect_rig_hash:08x}")
    if not (np.isfinite(t0) and np.isfinite(rate) and rate > 0):
        raise FrameError(f"bad time {t0} s or sample rate {rate} Hz")
    data = np.frombuffer(buf, dtype="<f4", count=n_ch * n, offset=HEADER_BYTES).reshape(n_ch, n)
    return UdpFrame(rh, seq, t0, rate, data.astype(np.float32), flags)
