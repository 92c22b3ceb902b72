"""CAN frames described in YAML: the place to put a vendor's protocol (``configs/hw.yaml``).

The direct-drive shoulder modules (RJSIIT-17-RevB2/B5, J1/J2), the joint torque sensors (TK17-191151), the
joint encoders (3590S-2-104L on the rotation joints, QY2204-SSI on the elbow, read out as absolute counts) and
the IMU fusion box all speak fixed-layout frames whose layout their vendors define. None of those manuals is at
hand, so ``configs/hw.yaml`` ships a plausible layout for each; replacing it with the vendor's is a config edit,
no code changes. A frame spec::

    id: 0x141              # 11-bit identifier (extended: true for 29 bit)
    dlc: 8                 # exact data length; any other length is rejected
    const: {7: 0x01}       # bytes with a fixed value: written on encode, checked on decode
    fields:
      torque_nm: {byte: 0, length: 2, signed: true, endian: little, scale: 0.01, offset: 0.0,
                  limits: [-60.0, 60.0], mask: null}

A field is the integer in bytes ``byte .. byte+length−1`` (``endian`` little|big, two's complement when
``signed``; ``mask`` keeps only those bits, e.g. 0x3FFFF for an 18-bit SSI count, before the sign); its physical
value is ``raw · scale + offset``. Decoding rejects (returns None; the caller counts the reason) a wrong DLC, a
mismatching const byte, and a value outside ``limits``. Encoding clamps to ``limits`` and to the field's integer
range and rounds to the nearest code. Bad specs are one :class:`~atp_warp.config.BadInput` line at load.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from atp_warp.config import BadInput, yaml_bool, yaml_choice

REJECT_DLC = "bad_dlc"
REJECT_CONST = "bad_content"
REJECT_RANGE = "out_of_range"


@dataclasses.dataclass(frozen=True)
class Field:
    """One scaled integer field of a frame (module docstring)."""

    name: str
    byte: int
    length: int
    signed: bool
    little: bool
    scale: float
    offset: float
    lo: float
    hi: float
    mask: int | None

    def raw_range(self) -> tuple[int, int]:
        bits = self.mask.bit_length() if self.mask else 8 * self.length
        return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if self.signed else (0, (1 << bits) - 1)

    def decode(self, data: bytes) -> float:
        raw = int.from_bytes(data[self.byte:self.byte + self.length], "little" if self.little else "big")
        if self.mask:
            raw &= self.mask
            bits = self.mask.bit_length()
        else:
            bits = 8 * self.length
        if self.signed and raw >= 1 << (bits - 1):
            raw -= 1 << bits
        return raw * self.scale + self.offset

    def encode_raw(self, value: float) -> int:
        value = self.lo if value < self.lo else self.hi if value > self.hi else value
        lo, hi = self.raw_range()
        raw = int(round((value - self.offset) / self.scale))
        return lo if raw < lo else hi if raw > hi else raw


@dataclasses.dataclass(frozen=True)
class FrameSpec:
    """A frame: identifier, exact DLC, constant bytes and named fields."""

    name: str
    can_id: int
    dlc: int
    extended: bool
    fields: tuple[Field, ...]
    const: tuple[tuple[int, int], ...]

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def decode(self, data: bytes) -> tuple[dict[str, float] | None, str | None]:
        """(values, None) or (None, reject reason). Never raises for any input bytes."""
        if len(data) != self.dlc:
            return None, REJECT_DLC
        for i, v in self.const:
            if data[i] != v:
                return None, REJECT_CONST
        out = {}
        for f in self.fields:
            x = f.decode(data)
            if not f.lo <= x <= f.hi:
                return None, REJECT_RANGE
            out[f.name] = x
        return out, None

    def encode(self, values: dict[str, float]) -> bytes:
        """Data bytes; fields missing from ``values`` are 0 (clamped into their limits)."""
        buf = bytearray(self.dlc)
        for i, v in self.const:
            buf[i] = v
        for f in self.fields:
            raw = f.encode_raw(float(values.get(f.name, 0.0)))
            if f.mask:
                raw &= f.mask
            buf[f.byte:f.byte + f.length] = (raw % (1 << (8 * f.length))).to_bytes(
                f.length, "little" if f.little else "big")
        return bytes(buf)

    def value_of(self, name: str, values: dict[str, float]) -> float:
        """What the receiver decodes for field ``name`` after :meth:`encode` (the quantised value)."""
        f = self.field(name)
        return f.decode(self.encode(values))


def _int(d: dict, key: str, src: str, lo: int, hi: int, default: Any = None) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise BadInput(f"{src}: {key} must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def _float(d: dict, key: str, src: str, default: Any = None) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadInput(f"{src}: {key} must be a finite number, got {v!r}")
    return float(v)


def field_from_dict(name: str, d: Any, dlc: int, src: str) -> Field:
    """One field spec (module docstring); checks that it fits the frame."""
    src = f"{src}.fields.{name}"
    if not isinstance(d, dict):
        raise BadInput(f"{src}: expected a mapping with byte, length, signed, endian, scale, limits")
    unknown = set(d) - {"byte", "length", "signed", "endian", "scale", "offset", "limits", "mask"}
    if unknown:
        raise BadInput(f"{src}: unknown keys {sorted(unknown)}")
    byte = _int(d, "byte", src, 0, 7)
    length = _int(d, "length", src, 1, 8)
    if byte + length > dlc:
        raise BadInput(f"{src}: bytes {byte}..{byte + length - 1} do not fit a frame of dlc {dlc}")
    endian = yaml_choice(d, "endian", ("little", "big"), src, "little")
    signed = yaml_bool(d, "signed", src, False)
    scale = _float(d, "scale", src, 1.0)
    if scale == 0:
        raise BadInput(f"{src}: scale must not be 0")
    lim = d.get("limits")
    if (not isinstance(lim, (list, tuple)) or len(lim) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in lim)
            or not lim[0] < lim[1]):
        raise BadInput(f"{src}: limits must be [lo, hi] with lo < hi, got {lim!r}")
    mask = d.get("mask")
    if mask is not None and (isinstance(mask, bool) or not isinstance(mask, int) or mask <= 0
                             or mask.bit_length() > 8 * length):
        raise BadInput(f"{src}: mask must be a positive integer of at most {8 * length} bits, got {mask!r}")
    return Field(name, byte, length, signed, endian == "little", scale, _float(d, "offset", src, 0.0),
                 float(lim[0]), float(lim[1]), mask)


def frame_from_dict(name: str, d: Any, src: str, required: tuple[str, ...] = ()) -> FrameSpec:
    """One frame spec; ``required`` field names must be present. Overlapping fields are rejected."""
    src = f"{src}: {name}"
    if not isinstance(d, dict):
        raise BadInput(f"{src}: expected a mapping with id, dlc, fields")
    unknown = set(d) - {"id", "dlc", "extended", "fields", "const"}
    if unknown:
        raise BadInput(f"{src}: unknown keys {sorted(unknown)}")
    extended = bool(d.get("extended", False))
    can_id = _int(d, "id", src, 0, 0x1FFFFFFF if extended else 0x7FF)
    dlc = _int(d, "dlc", src, 0, 8)
    fields_d = d.get("fields") or {}
    if not isinstance(fields_d, dict):
        raise BadInput(f"{src}: fields must be a mapping name -> field")
    fields = tuple(field_from_dict(str(k), v, dlc, src) for k, v in fields_d.items())
    missing = [r for r in required if r not in fields_d]
    if missing:
        raise BadInput(f"{src}: missing field(s) {missing}")
    used: dict[int, str] = {}
    for f in fields:
        for b in range(f.byte, f.byte + f.length):
            if b in used:
                raise BadInput(f"{src}: fields {used[b]} and {f.name} overlap at byte {b}")
            used[b] = f.name
    const_d = d.get("const") or {}
    if not isinstance(const_d, dict):
        raise BadInput(f"{src}: const must be a mapping byte -> value")
    const = []
    for k, v in const_d.items():
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < dlc or k in used:
            raise BadInput(f"{src}: const byte {k!r} is outside the frame or overlaps a field")
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0xFF:
            raise BadInput(f"{src}: const value at byte {k} must be 0..255, got {v!r}")
        const.append((k, v))
    return FrameSpec(name, can_id, dlc, extended, fields, tuple(sorted(const)))


def raw_frame(name: str, d: Any, src: str) -> tuple[int, bytes]:
    """A fixed frame ``{id, data: [bytes]}`` (e.g. a module's disable command) as (id, data)."""
    src = f"{src}: {name}"
    if not isinstance(d, dict):
        raise BadInput(f"{src}: expected a mapping with id and data")
    can_id = _int(d, "id", src, 0, 0x7FF)
    data = d.get("data")
    if (not isinstance(data, list) or len(data) > 8
            or not all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b <= 255 for b in data)):
        raise BadInput(f"{src}: data must be a list of at most 8 bytes 0..255, got {data!r}")
    return can_id, bytes(data)
