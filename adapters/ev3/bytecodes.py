"""The brick's side of direct commands: opcodes and parameter decoding, for the fake brick.

Written from LEGO's EV3 firmware and communication developer kits, independently of
``ev3_dc``, so the fake checks the frames the transport builds instead of sharing its encoder.

A parameter is one byte, or one byte and a value:

* short form (bit 7 clear): bit 6 clear, a constant in bits 0..5 (bit 5 the sign: -32..31);
  bit 6 set, a variable (bit 5: global, else local) at index bits 0..4;
* long form (bit 7 set): bit 6 variable, bit 5 global; bits 0..2: 1, 2 or 4 value bytes
  (little endian, constants signed) follow, or 4 with bit 2 (``0x84``): a zero-terminated
  string follows.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "DIRECT_REPLY",
    "DIRECT_REPLY_ERROR",
    "Param",
    "ParamError",
    "read_param",
]

# command types (byte 4 of a frame) and reply types
DIRECT_COMMAND_REPLY = 0x00
DIRECT_COMMAND_NO_REPLY = 0x80
SYSTEM_COMMAND_REPLY = 0x01
SYSTEM_COMMAND_NO_REPLY = 0x81
DIRECT_REPLY = 0x02
DIRECT_REPLY_ERROR = 0x04
SYSTEM_REPLY_ERROR = 0x05

# opcodes (the families opMove, opAdd .. opDiv, opOr .. opXor, opCp_* and opJr_* are laid out
# by type, 8/16/32/F, from their first code; see adapters/ev3/vm.py)
OP_NOP = 0x01
OP_JR = 0x40
OP_JR_FALSE = 0x41
OP_JR_TRUE = 0x42
OP_JR_NAN = 0x43
OP_INFO = 0x7C
OP_UI_READ = 0x81
OP_MATH = 0x8D
OP_INPUT_DEVICE = 0x99
OP_INPUT_READSI = 0x9D
OP_OUTPUT_RESET = 0xA2
OP_OUTPUT_STOP = 0xA3
OP_OUTPUT_POWER = 0xA4
OP_OUTPUT_SPEED = 0xA5
OP_OUTPUT_START = 0xA6
OP_OUTPUT_POLARITY = 0xA7
OP_OUTPUT_READ = 0xA8
OP_OUTPUT_TEST = 0xA9
OP_OUTPUT_READY = 0xAA
OP_OUTPUT_STEP_POWER = 0xAC
OP_OUTPUT_TIME_POWER = 0xAD
OP_OUTPUT_STEP_SPEED = 0xAE
OP_OUTPUT_TIME_SPEED = 0xAF
OP_OUTPUT_CLR_COUNT = 0xB2
OP_OUTPUT_GET_COUNT = 0xB3
OP_MEMORY_USAGE = 0xC5
OP_COM_GET = 0xD3
OP_COM_SET = 0xD4

# sub-commands
INPUT_GET_TYPEMODE = 0x05
INPUT_READY_PCT = 0x1B
INPUT_READY_RAW = 0x1C
INPUT_READY_SI = 0x1D
INFO_GET_VOLUME = 0x04
INFO_SET_VOLUME = 0x05
INFO_GET_MINUTES = 0x06
INFO_SET_MINUTES = 0x07
COM_GET_BRICKNAME = 0x0D
COM_GET_NETWORK = 0x0E
COM_SET_BRICKNAME = 0x08
MATH_EXP = 0x01
MATH_MOD = 0x02
MATH_FLOOR = 0x03
MATH_CEIL = 0x04
MATH_ROUND = 0x05
MATH_ABS = 0x06
MATH_NEGATE = 0x07
MATH_SQRT = 0x08
MATH_LOG = 0x09
MATH_LN = 0x0A
UI_GET_VBATT = 0x01
UI_GET_IBATT = 0x02
UI_GET_OS_VERS = 0x03
UI_GET_HW_VERS = 0x09
UI_GET_FW_VERS = 0x0A
UI_GET_FW_BUILD = 0x0B
UI_GET_OS_BUILD = 0x0C
UI_GET_LBATT = 0x12


class ParamError(ValueError):
    """A malformed parameter (the real brick would answer with an error)."""


@dataclass(frozen=True)
class Param:
    """One decoded parameter: a constant, a local or global variable, or a string."""

    kind: Literal["const", "local", "global", "string"]
    value: int | str


_LONG_SIZES = {1: ("<b", "<B", 1), 2: ("<h", "<H", 2), 3: ("<i", "<I", 4)}


def read_param(ops: bytes, i: int) -> tuple[Param, int]:
    """Decode the parameter at ``ops[i]``; return it and the index after it."""
    if i >= len(ops):
        raise ParamError(f"a parameter is missing at byte {i}")
    head = ops[i]
    if not head & 0x80:  # short form
        if head & 0x40:
            kind: Literal["local", "global"] = "global" if head & 0x20 else "local"
            return Param(kind, head & 0x1F), i + 1
        value = head & 0x1F
        return Param("const", value - 32 if head & 0x20 else value), i + 1
    if head == 0x84:  # zero-terminated string
        end = ops.find(b"\x00", i + 1)
        if end < 0:
            raise ParamError(f"an unterminated string at byte {i}")
        return Param("string", ops[i + 1 : end].decode("utf-8", "replace")), end + 1
    size = head & 0x07
    if size not in _LONG_SIZES:
        raise ParamError(f"unknown parameter form 0x{head:02X} at byte {i}")
    signed, unsigned, width = _LONG_SIZES[size]
    raw = ops[i + 1 : i + 1 + width]
    if len(raw) < width:
        raise ParamError(f"a parameter is cut short at byte {i}")
    if head & 0x40:
        (index,) = struct.unpack(unsigned, raw)
        return Param("global" if head & 0x20 else "local", int(index)), i + 1 + width
    (value,) = struct.unpack(signed, raw)
    return Param("const", int(value)), i + 1 + width
