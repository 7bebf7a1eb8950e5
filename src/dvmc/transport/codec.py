"""The wire codec: every message of :mod:`dvmc.messages` as a compact, versioned binary frame.

No pickle, no JSON: a fixed header, then the message's fields **in their dataclass declaration
order**, little-endian, no padding. Floats are IEEE-754 binary64, so a round trip is bit-exact
(``-0.0`` and subnormals included; NaN and infinities never reach the wire because the messages
refuse them). Every message has exactly one encoding: :func:`decode` accepts a frame only if
:func:`encode` of the decoded message gives back the same bytes (bools must be 0 or 1, enum codes
must be known, no trailing bytes).

Frame header (4 bytes)
----------------------

====== ==== ======================================================================
offset type meaning
====== ==== ======================================================================
0      2s   magic ``b"DV"``
2      u8   schema version, :data:`dvmc.messages.SCHEMA_VERSION` (currently 1)
3      u8   message-type code (table below)
====== ==== ======================================================================

Field encodings: ``i64`` signed 64-bit integer; ``f64`` binary64; ``bool`` u8 0/1;
``enum`` u8 code (tables below); ``str`` u16 byte length + UTF-8 bytes;
``f64[r,c]`` ``r*c`` binary64 values in C (row-major) order; ``i64[]`` u16 count ``n`` + ``n``
signed 64-bit integers (a tuple of ints).

Message-type codes (fixed; never renumber, only append)
--------------------------------------------------------

==== =================
code message
==== =================
1    RobotState
2    Claim
3    NegotiationBid
4    PriorityRelease
5    HandObservation
6    JointState
7    JointTarget
8    ClockTick
9    GripperState
10   Hello
11   Ready
12   Join
13   Roster
14   ReplayEnd
15   Stop
16   ArmFault
17   BlockObservation
==== =================

Enum codes (fixed; never renumber, only append)
-----------------------------------------------

- ``Status``: idle 0, moving 1, grasping 2, releasing 3, holding 4, resting 5, frozen 6
- ``ClaimKind``: block 0, cell 1
- ``ClaimAction``: claim 0, release 1, done 2
- ``ArmFaultKind``: protective stop 0, emergency stop 1, link lost 2, the control script
  stopped 3, targets refused 4, the controller refused servoJ 5, fault (other) 6 (wire codes,
  not the numeric fault codes of :data:`dvmc.messages.ARM_FAULT_CODES`)

Payload layouts (offsets after the 4-byte header)
-------------------------------------------------

RobotState (code 1, 346 bytes payload, 350 bytes frame)::

    0    i64        robot_id
    8    f64        t
    16   i64        seq
    24   f64[12,3]  points
    312  f64[3]     tool
    336  enum       status (Status)
    337  i64        holding
    345  bool       prioritised

Claim (code 2, 20 + n bytes payload, n = UTF-8 length of agent_id, at most 256)::

    0    str        agent_id (u16 n, then n bytes)
    2+n  f64        t
    10+n enum       kind (ClaimKind)
    11+n i64        item
    19+n enum       action (ClaimAction)

NegotiationBid (code 3, 75 bytes payload)::

    0    i64        robot_id
    8    i64        round_id
    16   f64        t
    24   bool       stalled
    25   bool       resting
    26   bool       handling
    27   f64        nearest_robot_m
    35   f64        target_distance_m
    43   i64        count
    51   f64[3]     position

PriorityRelease (code 4, 24 bytes payload)::

    0    i64        robot_id
    8    i64        round_id
    16   f64        t

HandObservation (code 5, 520 bytes payload)::

    0    i64        human_id
    8    f64        t_capture
    16   f64[21,3]  keypoints

JointState (code 6, 112 bytes payload)::

    0    i64        robot_id
    8    f64        t
    16   f64[6]     q
    64   f64[6]     dq

JointTarget (code 7, 64 bytes payload)::

    0    i64        robot_id
    8    f64        t
    16   f64[6]     q_d

ClockTick (code 8, 16 bytes payload)::

    0    f64        t
    8    i64        step

GripperState (code 9, 33 bytes payload)::

    0    i64        robot_id
    8    f64        t
    16   f64        width_m
    24   f64        force_n
    32   bool       closed

Hello (code 10, 10 + n bytes payload, n = UTF-8 length of name)::

    0    f64        t
    8    str        name (u16 n, then n bytes)

Ready (code 11) and Join (code 12), 8 bytes payload::

    0    i64        robot_id

Roster (code 13, 10 + 8·n bytes payload, n robots)::

    0    f64        t
    8    i64[]      robots (u16 n, then n i64, strictly increasing)

ReplayEnd (code 14, 16 bytes payload)::

    0    f64        t
    8    i64        count

Stop (code 15, 10 + n bytes payload, n = UTF-8 length of reason)::

    0    f64        t
    8    str        reason (u16 n, then n bytes)

ArmFault (code 16, 17 bytes payload)::

    0    i64        robot_id
    8    f64        t
    16   enum       fault (ArmFaultKind)

BlockObservation (code 17, 40 bytes payload)::

    0    i64        block_id
    8    f64        t_capture
    16   f64[3]     position

Errors
------
:func:`decode` raises :class:`~dvmc.errors.MessageError` and nothing else for any input it
refuses: not bytes-like, wrong magic, wrong version, unknown type code, truncated frame,
trailing bytes, bad UTF-8, an ``i64[]`` count beyond the frame, unknown enum code, a bool byte
other than 0/1, and any content the message's own validation refuses (NaN, infinity, negative
id...). :func:`encode` raises :class:`~dvmc.errors.MessageError` for an object that is not a message
or a value that does not fit its wire type (an integer outside i64, a string longer than 65535 UTF-8
bytes).
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Mapping
from enum import StrEnum
from types import MappingProxyType
from typing import Any

import numpy as np

from dvmc.errors import MessageError
from dvmc.messages import (
    N_BODY_POINTS,
    N_HAND_KEYPOINTS,
    SCHEMA_VERSION,
    ArmFault,
    ArmFaultKind,
    BlockObservation,
    Claim,
    ClaimAction,
    ClaimKind,
    ClockTick,
    GripperState,
    HandObservation,
    Hello,
    Join,
    JointState,
    JointTarget,
    Message,
    NegotiationBid,
    PriorityRelease,
    Ready,
    ReplayEnd,
    RobotState,
    Roster,
    Status,
    Stop,
)

__all__ = [
    "ENUM_CODES",
    "FIELD_LAYOUTS",
    "HEADER_SIZE",
    "MAGIC",
    "TYPE_CODES",
    "decode",
    "encode",
]

MAGIC = b"DV"
HEADER_SIZE = 4
_HEADER = struct.Struct("<2sBB")
_U16 = struct.Struct("<H")
_F64 = np.dtype("<f8")

if not 0 <= SCHEMA_VERSION <= 0xFF:  # pragma: no cover - guards a future edit of messages.py
    raise RuntimeError(f"SCHEMA_VERSION {SCHEMA_VERSION} does not fit the u8 header field")

# The explicit, documented type-code table. Never derived from MESSAGE_TYPES' order.
TYPE_CODES: Mapping[type, int] = MappingProxyType({
    RobotState: 1,
    Claim: 2,
    NegotiationBid: 3,
    PriorityRelease: 4,
    HandObservation: 5,
    JointState: 6,
    JointTarget: 7,
    ClockTick: 8,
    GripperState: 9,
    Hello: 10,
    Ready: 11,
    Join: 12,
    Roster: 13,
    ReplayEnd: 14,
    Stop: 15,
    ArmFault: 16,
    BlockObservation: 17,
})

# The explicit, documented enum-code tables (value -> u8 code).
ENUM_CODES: Mapping[type[StrEnum], Mapping[StrEnum, int]] = MappingProxyType({
    Status: MappingProxyType({
        Status.IDLE: 0,
        Status.MOVING: 1,
        Status.GRASPING: 2,
        Status.RELEASING: 3,
        Status.HOLDING: 4,
        Status.RESTING: 5,
        Status.FROZEN: 6,
    }),
    ClaimKind: MappingProxyType({ClaimKind.BLOCK: 0, ClaimKind.CELL: 1}),
    ClaimAction: MappingProxyType({
        ClaimAction.CLAIM: 0,
        ClaimAction.RELEASE: 1,
        ClaimAction.DONE: 2,
    }),
    ArmFaultKind: MappingProxyType({
        ArmFaultKind.PROTECTIVE_STOP: 0,
        ArmFaultKind.EMERGENCY_STOP: 1,
        ArmFaultKind.LINK_LOST: 2,
        ArmFaultKind.SCRIPT_STOPPED: 3,
        ArmFaultKind.TARGETS_REFUSED: 4,
        ArmFaultKind.SERVOJ_REFUSED: 5,
        ArmFaultKind.OTHER: 6,
    }),
})

# Wire kind of every field, in dataclass declaration order (the order on the wire).
# A kind is "i64", "f64", "bool", "str", "i64[]", an enum class, or a tuple shape (an f64 array).
FieldKind = str | type[StrEnum] | tuple[int, ...]
FIELD_LAYOUTS: Mapping[type, tuple[tuple[str, FieldKind], ...]] = MappingProxyType({
    RobotState: (
        ("robot_id", "i64"), ("t", "f64"), ("seq", "i64"),
        ("points", (N_BODY_POINTS, 3)), ("tool", (3,)),
        ("status", Status), ("holding", "i64"), ("prioritised", "bool"),
    ),
    Claim: (
        ("agent_id", "str"), ("t", "f64"), ("kind", ClaimKind), ("item", "i64"),
        ("action", ClaimAction),
    ),
    NegotiationBid: (
        ("robot_id", "i64"), ("round_id", "i64"), ("t", "f64"),
        ("stalled", "bool"), ("resting", "bool"), ("handling", "bool"),
        ("nearest_robot_m", "f64"), ("target_distance_m", "f64"), ("count", "i64"),
        ("position", (3,)),
    ),
    PriorityRelease: (("robot_id", "i64"), ("round_id", "i64"), ("t", "f64")),
    HandObservation: (
        ("human_id", "i64"), ("t_capture", "f64"), ("keypoints", (N_HAND_KEYPOINTS, 3)),
    ),
    JointState: (("robot_id", "i64"), ("t", "f64"), ("q", (6,)), ("dq", (6,))),
    JointTarget: (("robot_id", "i64"), ("t", "f64"), ("q_d", (6,))),
    ClockTick: (("t", "f64"), ("step", "i64")),
    GripperState: (("robot_id", "i64"), ("t", "f64"), ("width_m", "f64"), ("force_n", "f64"),
                   ("closed", "bool")),
    Hello: (("t", "f64"), ("name", "str")),
    Ready: (("robot_id", "i64"),),
    Join: (("robot_id", "i64"),),
    Roster: (("t", "f64"), ("robots", "i64[]")),
    ReplayEnd: (("t", "f64"), ("count", "i64")),
    Stop: (("t", "f64"), ("reason", "str")),
    ArmFault: (("robot_id", "i64"), ("t", "f64"), ("fault", ArmFaultKind)),
    BlockObservation: (("block_id", "i64"), ("t_capture", "f64"), ("position", (3,))),
})

_MAX_STR_BYTES = 0xFFFF
_MAX_INTS = 0xFFFF


# --------------------------------------------------------------------------------------------
# Compiled layouts: runs of consecutive scalar fields become one struct.Struct.
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, slots=True)
class _Scalars:
    """A run of consecutive scalar fields packed with one ``struct.Struct``."""

    names: tuple[str, ...]
    kinds: tuple[FieldKind, ...]
    packer: struct.Struct
    # (index in the run, kind, name) of every bool/enum field: mapped on encode, checked on decode
    conversions: tuple[tuple[int, FieldKind, str], ...]


@dataclasses.dataclass(frozen=True, slots=True)
class _Array:
    name: str
    shape: tuple[int, ...]
    count: int
    nbytes: int


@dataclasses.dataclass(frozen=True, slots=True)
class _String:
    name: str


@dataclasses.dataclass(frozen=True, slots=True)
class _Ints:
    """A variable-length tuple of i64 (u16 count first)."""

    name: str


_Segment = _Scalars | _Array | _String | _Ints

_SCALAR_CHAR = {"i64": "q", "f64": "d", "bool": "B"}


@dataclasses.dataclass(frozen=True, slots=True)
class _Layout:
    cls: type
    code: int
    header: bytes
    segments: tuple[_Segment, ...]
    fixed_size: int | None  # whole frame size if the message has no string field


def _compile(cls: type, code: int, fields: tuple[tuple[str, FieldKind], ...]) -> _Layout:
    declared = tuple(f.name for f in dataclasses.fields(cls))
    if declared != tuple(name for name, _ in fields):  # pragma: no cover - edit-time guard
        raise RuntimeError(f"codec layout of {cls.__name__} does not match its fields {declared}")
    segments: list[_Segment] = []
    run: list[tuple[str, FieldKind]] = []

    def flush() -> None:
        if run:
            fmt = "<" + "".join(
                _SCALAR_CHAR[k] if isinstance(k, str) else "B" for _, k in run
            )
            segments.append(_Scalars(
                names=tuple(n for n, _ in run),
                kinds=tuple(k for _, k in run),
                packer=struct.Struct(fmt),
                conversions=tuple(
                    (i, k, n) for i, (n, k) in enumerate(run) if k == "bool" or isinstance(k, type)
                ),
            ))
            run.clear()

    for name, kind in fields:
        if isinstance(kind, tuple):
            flush()
            count = int(np.prod(kind))
            segments.append(_Array(name, kind, count, count * _F64.itemsize))
        elif kind == "str":
            flush()
            segments.append(_String(name))
        elif kind == "i64[]":
            flush()
            segments.append(_Ints(name))
        else:
            run.append((name, kind))
    flush()
    fixed_size: int | None = HEADER_SIZE
    for seg in segments:
        if isinstance(seg, _String | _Ints):
            fixed_size = None
            break
        fixed_size += seg.packer.size if isinstance(seg, _Scalars) else seg.nbytes
    return _Layout(
        cls, code, _HEADER.pack(MAGIC, SCHEMA_VERSION, code), tuple(segments), fixed_size
    )


_BY_TYPE: dict[type, _Layout] = {
    cls: _compile(cls, code, FIELD_LAYOUTS[cls]) for cls, code in TYPE_CODES.items()
}
_BY_CODE: dict[int, _Layout] = {layout.code: layout for layout in _BY_TYPE.values()}
_ENUM_FROM_CODE: dict[type, dict[int, StrEnum]] = {
    enum: {code: member for member, code in table.items()} for enum, table in ENUM_CODES.items()
}


# --------------------------------------------------------------------------------------------
# encode
# --------------------------------------------------------------------------------------------

def _scalar_to_wire(kind: FieldKind, name: str, value: Any) -> int | float:
    if kind == "bool":
        return 1 if value else 0
    if isinstance(kind, type):
        try:
            return ENUM_CODES[kind][value]
        except KeyError:
            raise MessageError(f"{name}: no wire code for {kind.__name__} {value!r:.60}") from None
    return value


def encode(msg: Message) -> bytes:
    """Return the binary frame of ``msg`` (layout in the module docstring).

    Raises :class:`~dvmc.errors.MessageError` if ``msg`` is not a message of
    :data:`dvmc.messages.MESSAGE_TYPES` or a value does not fit its wire type.
    """
    layout = _BY_TYPE.get(type(msg))
    if layout is None:
        raise MessageError(f"cannot encode {type(msg).__name__}: not a dvmc message")
    parts: list[bytes] = [layout.header]
    try:
        for seg in layout.segments:
            if isinstance(seg, _Scalars):
                values = [getattr(msg, n) for n in seg.names]
                for i, kind, name in seg.conversions:
                    values[i] = _scalar_to_wire(kind, name, values[i])
                parts.append(seg.packer.pack(*values))
            elif isinstance(seg, _Array):
                arr = getattr(msg, seg.name)
                if not isinstance(arr, np.ndarray) or arr.shape != seg.shape:
                    raise MessageError(f"{seg.name}: expected an array shaped {seg.shape}")
                parts.append(arr.astype(_F64, copy=False).tobytes())
            elif isinstance(seg, _Ints):
                ints = getattr(msg, seg.name)
                if len(ints) > _MAX_INTS:
                    raise MessageError(f"{seg.name}: {len(ints)} integers > {_MAX_INTS}")
                parts.append(_U16.pack(len(ints)))
                parts.append(struct.pack(f"<{len(ints)}q", *ints))
            else:
                raw = getattr(msg, seg.name).encode("utf-8")
                if len(raw) > _MAX_STR_BYTES:
                    raise MessageError(f"{seg.name}: {len(raw)} UTF-8 bytes > {_MAX_STR_BYTES}")
                parts.append(_U16.pack(len(raw)))
                parts.append(raw)
    except MessageError:
        raise
    except (struct.error, TypeError, ValueError, AttributeError, OverflowError) as exc:
        # UnicodeEncodeError (a lone surrogate) is a ValueError
        raise MessageError(f"cannot encode {layout.cls.__name__}: {exc}") from exc
    return b"".join(parts)


# --------------------------------------------------------------------------------------------
# decode
# --------------------------------------------------------------------------------------------

def _scalar_from_wire(kind: FieldKind, name: str, value: int | float) -> Any:
    if kind == "bool":
        if value == 0:
            return False
        if value == 1:
            return True
        raise MessageError(f"{name}: bool byte {value}, expected 0 or 1")
    if isinstance(kind, type):
        member = _ENUM_FROM_CODE[kind].get(int(value))
        if member is None:
            raise MessageError(f"{name}: unknown {kind.__name__} code {value}")
        return member
    return value


def _need(layout: _Layout, what: str, offset: int, size: int, total: int) -> None:
    if offset + size > total:
        raise MessageError(
            f"{layout.cls.__name__}: truncated frame at {what} "
            f"(need {offset + size} bytes, have {total})"
        )


def _decode_payload(layout: _Layout, view: memoryview) -> Message:
    total = len(view)
    fixed = layout.fixed_size
    if fixed is not None and total != fixed:
        if total > fixed:
            raise MessageError(
                f"{layout.cls.__name__}: {total - fixed} trailing bytes after a {fixed}-byte frame"
            )
        raise MessageError(
            f"{layout.cls.__name__}: truncated frame ({total} bytes, expected {fixed})"
        )
    offset = HEADER_SIZE
    values: list[Any] = []
    for seg in layout.segments:
        if isinstance(seg, _Scalars):
            size = seg.packer.size
            if fixed is None:
                _need(layout, seg.names[0], offset, size, total)
            raw = seg.packer.unpack_from(view, offset)
            if seg.conversions:
                start = len(values)
                values.extend(raw)
                for i, kind, name in seg.conversions:
                    values[start + i] = _scalar_from_wire(kind, name, raw[i])
            else:
                values.extend(raw)
            offset += size
        elif isinstance(seg, _Array):
            if fixed is None:
                _need(layout, seg.name, offset, seg.nbytes, total)
            values.append(
                np.frombuffer(view, dtype=_F64, count=seg.count, offset=offset).reshape(seg.shape)
            )
            offset += seg.nbytes
        elif isinstance(seg, _Ints):
            _need(layout, seg.name, offset, _U16.size, total)
            (n,) = _U16.unpack_from(view, offset)
            offset += _U16.size
            _need(layout, seg.name, offset, 8 * n, total)
            values.append(struct.unpack_from(f"<{n}q", view, offset))
            offset += 8 * n
        else:
            _need(layout, seg.name, offset, _U16.size, total)
            (n,) = _U16.unpack_from(view, offset)
            offset += _U16.size
            _need(layout, seg.name, offset, n, total)
            try:
                values.append(str(view[offset:offset + n], "utf-8"))
            except UnicodeDecodeError as exc:
                raise MessageError(f"{seg.name}: invalid UTF-8 ({exc.reason})") from None
            offset += n
    if offset != total:
        raise MessageError(
            f"{layout.cls.__name__}: {total - offset} trailing bytes after a {offset}-byte frame"
        )
    return layout.cls(*values)


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Return the message encoded in the frame ``data`` (layout in the module docstring).

    Raises :class:`~dvmc.errors.MessageError`, and no other exception, for any input that is
    not exactly one valid frame.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(f"cannot decode {type(data).__name__}: expected bytes")
    try:
        view = memoryview(data).cast("B")
        if len(view) < HEADER_SIZE:
            raise MessageError(f"truncated frame: {len(view)} bytes, header needs {HEADER_SIZE}")
        magic, version, code = _HEADER.unpack_from(view, 0)
        if magic != MAGIC:
            raise MessageError(f"bad magic {magic!r}, expected {MAGIC!r}")
        if version != SCHEMA_VERSION:
            raise MessageError(f"schema version {version}, expected {SCHEMA_VERSION}")
        layout = _BY_CODE.get(code)
        if layout is None:
            raise MessageError(f"unknown message-type code {code}")
        return _decode_payload(layout, view)
    except MessageError:
        raise
    except (struct.error, ValueError, TypeError, OverflowError, KeyError, IndexError) as exc:
        raise MessageError(f"undecodable frame: {type(exc).__name__}: {exc}") from exc

