"""The fake brick's direct-command interpreter: a small EV3 virtual machine.

:func:`execute` runs the operations of one frame the way the stock firmware's VM does (LEGO's EV3
firmware and communication developer kits: the opcode tables, parameter encodings and memory rules),
against a :class:`~sensorimotor.adapters.ev3.physics.FakePusherBrick`, and returns the frame's
global memory (the reply). Written from those documents, independently of ``ev3_dc``, so that frames
built by ``ev3-dc``'s own classes (``EV3``, ``Motor``, ``Ultrasonic``) and by the adapter are
checked, not mirrored.

What a frame has: a local memory (``local_mem`` bytes, up to 63) and a global memory (``global_mem``
bytes, up to 1019, sent back in the reply); a parameter is a constant, a local or global variable (a
byte offset into that memory) or a string (:mod:`sensorimotor.adapters.ev3.bytecodes`). Every
parameter has the data type of its place in the opcode (DATA8, DATA16, DATA32, DATAF or a string); a
variable is read and written with that type's width, little endian.

Modelled (each checked against its documented parameter list):

* VM: opNop; opMove8_8 .. opMoveF_F (the 16 conversions; a float that is NaN becomes the
  integer type's NaN, others are truncated and saturated); opAdd/Sub/Mul/Div 8/16/32/F
  (integers wrap, an integer division by zero gives 0); opOr/And/Xor 8/16/32; opMath ABS,
  NEGATE, SQRT, EXP, ROUND, FLOOR, CEIL, LOG, LN; opCp_Lt .. opCp_Gteq (8/16/32/F, result DATA8);
  opJr, opJr_False, opJr_True, opJr_Nan, opJr_Lt .. opJr_Gteq (8/16/32/F): jumps relative to
  the next operation, inside the frame only;
* outputs: opOutput_Reset, _Stop, _Power, _Speed, _Start, _Polarity, _Read, _Test, _Ready,
  _Step_Power, _Time_Power, _Step_Speed, _Time_Speed, _Clr_Count, _Get_Count;
* inputs: opInput_Device GET_TYPEMODE, READY_SI, READY_RAW, READY_PCT; opInput_ReadSI;
* brick info: opMemory_Usage; opInfo GET/SET_VOLUME, GET/SET_MINUTES; opCom_Get
  GET_BRICKNAME, GET_NETWORK; opCom_Set SET_BRICKNAME; opUI_Read GET_VBATT, GET_IBATT,
  GET_LBATT and the version strings.

Anything else (sound, files, display, buttons, synchronised moves, other sensors) raises
:class:`VMError`, which the fake answers with the brick's error reply (0x04); so does a
malformed parameter, a variable outside the frame's memory, a constant where the opcode writes
a result, and a read of a port with nothing on it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from sensorimotor.adapters.ev3 import bytecodes as bc
from sensorimotor.adapters.ev3.bytecodes import Param, ParamError, read_param
from sensorimotor.adapters.ev3.physics import LARGE, MEDIUM, ULTRASONIC, FakePusherBrick

__all__ = ["MAX_GLOBAL", "MAX_LOCAL", "BrickInfo", "VMError", "Wait", "execute"]

MAX_GLOBAL = 1019
"""The most global memory a direct command may ask for (bytes)."""
MAX_LOCAL = 63
"""The most local memory a direct command may ask for (bytes)."""

Wait = Callable[[Callable[[], bool], float], None]
"""``wait(done, limit_s)``: let brick time pass until ``done()`` or ``limit_s`` brick seconds
(opOutput_Ready holds the reply until the motors are ready)."""


class VMError(ValueError):
    """The frame cannot be executed (unknown opcode, bad parameter, wrong device)."""


@dataclass
class BrickInfo:
    """What the fake reports about itself, and what it saw."""

    name: str = "FakeEV3"
    serial: str = "0016530A0B0C"
    ip: str = "127.0.0.1"
    os_version: str = "Linux 2.6.33-rc4"
    hw_version: str = "V0.60"
    fw_version: str = "V1.09H"
    os_build: str = "1803051132"
    fw_build: str = "1803051258"
    volts: float = 7.9
    amps: float = 0.2
    battery_percent: int = 80
    mem_total_kb: int = 6000
    mem_free_kb: int = 5000
    volume: int = 50
    sleep_minutes: int = 30
    opcodes: dict[int, int] = field(default_factory=dict)
    """How often each opcode was executed."""
    errors: list[str] = field(default_factory=list)


# -- data types -------------------------------------------------------------------------------
_INT_FORMATS = {"8": "<b", "16": "<h", "32": "<i"}
_INT_BITS = {"8": 8, "16": 16, "32": 32}
_NAN = {"8": -0x80, "16": -0x8000, "32": -0x80000000}
"""The firmware's integer NaN of each type (the most negative value)."""
_TYPES = ("8", "16", "32", "F")


def _wrap(value: int, kind: str) -> int:
    bits = _INT_BITS[kind]
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def _to_int(value: float, kind: str) -> int:
    """A float converted to an integer type: NaN stays NaN, others truncated, saturated."""
    if math.isnan(value):
        return _NAN[kind]
    limit = -_NAN[kind] - 1
    if math.isinf(value):
        return limit if value > 0 else -limit
    return max(-limit, min(limit, int(value)))


class _Frame:
    """One frame's operations, instruction pointer and memories."""

    def __init__(self, ops: bytes, global_mem: int, local_mem: int) -> None:
        self.ops = ops
        self.i = 0
        self.mem = {"global": bytearray(global_mem), "local": bytearray(local_mem)}

    def param(self) -> Param:
        p, self.i = read_param(self.ops, self.i)
        return p

    def sub(self) -> int:
        """A sub-command (a constant)."""
        p = self.param()
        if p.kind != "const" or not isinstance(p.value, int):
            raise VMError(f"expected a sub-command at byte {self.i}, got {p}")
        return p.value

    def _slot(self, p: Param, width: int) -> tuple[bytearray, int]:
        assert isinstance(p.value, int)
        memory = self.mem[p.kind]
        if p.value + width > len(memory):
            raise VMError(
                f"{p.kind} variable at {p.value} ({width} bytes) is outside the frame's "
                f"{p.kind} memory of {len(memory)} bytes"
            )
        return memory, p.value

    def read(self, kind: str) -> float:
        """An input parameter of type ``kind`` ("8", "16", "32" or "F")."""
        p = self.param()
        if p.kind == "string":
            raise VMError(f"expected a number at byte {self.i}, got the string {p.value!r}")
        if p.kind == "const":
            assert isinstance(p.value, int)
            return float(p.value) if kind == "F" else _wrap(p.value, kind)
        fmt = "<f" if kind == "F" else _INT_FORMATS[kind]
        memory, at = self._slot(p, struct.calcsize(fmt))
        (value,) = struct.unpack_from(fmt, memory, at)
        return float(value) if kind == "F" else int(value)

    def integer(self, kind: str = "32") -> int:
        return int(self.read(kind))

    def target(self) -> Param:
        """An output parameter: a variable (a constant cannot take a result)."""
        p = self.param()
        if p.kind not in ("local", "global"):
            raise VMError(f"expected a variable for a result at byte {self.i}, got {p}")
        return p

    def write(self, p: Param, kind: str, value: float) -> None:
        if kind == "F":
            memory, at = self._slot(p, 4)
            struct.pack_into("<f", memory, at, value)
            return
        fmt = _INT_FORMATS[kind]
        memory, at = self._slot(p, struct.calcsize(fmt))
        number = _to_int(value, kind) if isinstance(value, float) else _wrap(value, kind)
        struct.pack_into(fmt, memory, at, number)

    def out(self, kind: str, value: float) -> None:
        self.write(self.target(), kind, value)

    def out_text(self, length: int, text: str) -> None:
        p = self.target()
        if length < 1:
            raise VMError(f"a string result needs a length of at least 1, got {length}")
        memory, at = self._slot(p, length)
        raw = text.encode()[: length - 1]
        memory[at : at + length] = raw.ljust(length, b"\x00")

    def jump(self, offset: int) -> None:
        target = self.i + offset
        if not 0 <= target <= len(self.ops):
            raise VMError(f"a jump to byte {target} leaves the frame of {len(self.ops)} bytes")
        self.i = target


@dataclass
class _Context:
    brick: FakePusherBrick
    info: BrickInfo
    wait: Wait


_Handler = Callable[[_Frame, _Context], None]
_HANDLERS: dict[int, _Handler] = {}


def _op(code: int) -> Callable[[_Handler], _Handler]:
    def register(handler: _Handler) -> _Handler:
        _HANDLERS[code] = handler
        return handler

    return register


# -- the VM's own opcodes -----------------------------------------------------------------------
_op(bc.OP_NOP)(lambda f, c: None)


def _convert(value: float, source: str, dest: str) -> float:
    """A value of type ``source`` as type ``dest``: NaN stays NaN, integers saturate."""
    if source != "F" and value == _NAN[source]:
        value = math.nan
    if dest == "F":
        return float(value)
    return _to_int(float(value), dest)


def _move(source: str, dest: str) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        f.out(dest, _convert(f.read(source), source, dest))

    return handler


for _s, _src in enumerate(_TYPES):
    for _d, _dst in enumerate(_TYPES):
        _HANDLERS[0x30 + 4 * _s + _d] = _move(_src, _dst)


def _arith(name: str, kind: str) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        a, b = f.read(kind), f.read(kind)
        if kind == "F":
            if name == "div":
                result = a / b if b else (math.nan if a == 0 or math.isnan(a) else a * math.inf)
            else:
                result = {"add": a + b, "sub": a - b, "mul": a * b}[name]
            f.out(kind, float(result))
            return
        x, y = int(a), int(b)
        if name == "div":
            value = 0 if y == 0 else int(x / y)  # C division truncates toward zero
        else:
            value = {"add": x + y, "sub": x - y, "mul": x * y}[name]
        f.out(kind, _wrap(value, kind))

    return handler


for _n, _name in enumerate(("add", "sub", "mul", "div")):
    for _t, _kind in enumerate(_TYPES):
        _HANDLERS[0x10 + 4 * _n + _t] = _arith(_name, _kind)


def _logic(name: str, kind: str) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        a, b = f.integer(kind), f.integer(kind)
        f.out(kind, {"or": a | b, "and": a & b, "xor": a ^ b}[name])

    return handler


for _n, _name in enumerate(("or", "and", "xor")):
    for _t, _kind in enumerate(("8", "16", "32")):
        _HANDLERS[0x20 + 4 * _n + _t] = _logic(_name, _kind)

_COMPARE: dict[str, Callable[[float, float], bool]] = {
    "lt": lambda a, b: a < b,
    "gt": lambda a, b: a > b,
    "eq": lambda a, b: a == b,
    "ne": lambda a, b: a != b,
    "lteq": lambda a, b: a <= b,
    "gteq": lambda a, b: a >= b,
}
_COMPARE_ORDER = ("lt", "gt", "eq", "ne", "lteq", "gteq")


def _compare(name: str, kind: str) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        a, b = f.read(kind), f.read(kind)
        f.out("8", 1 if _COMPARE[name](a, b) else 0)

    return handler


def _branch(name: str, kind: str) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        a, b = f.read(kind), f.read(kind)
        offset = f.integer("32")
        if _COMPARE[name](a, b):
            f.jump(offset)

    return handler


for _n, _name in enumerate(_COMPARE_ORDER):
    for _t, _kind in enumerate(_TYPES):
        _HANDLERS[0x44 + 4 * _n + _t] = _compare(_name, _kind)
        _HANDLERS[0x64 + 4 * _n + _t] = _branch(_name, _kind)


@_op(bc.OP_JR)
def _jr(f: _Frame, c: _Context) -> None:
    f.jump(f.integer("32"))


def _jr_flag(jump_if: bool) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        flag = f.integer("8") != 0
        offset = f.integer("32")
        if flag == jump_if:
            f.jump(offset)

    return handler


_HANDLERS[bc.OP_JR_FALSE] = _jr_flag(False)
_HANDLERS[bc.OP_JR_TRUE] = _jr_flag(True)


@_op(bc.OP_JR_NAN)
def _jr_nan(f: _Frame, c: _Context) -> None:
    value = f.read("F")
    offset = f.integer("32")
    if math.isnan(value):
        f.jump(offset)


def _round(x: float) -> float:
    """C's roundf: halves away from zero."""
    return math.copysign(math.floor(abs(x) + 0.5), x) if math.isfinite(x) else x


def _log(base: float | None) -> Callable[[float], float]:
    def log(x: float) -> float:
        if x < 0 or math.isnan(x):
            return math.nan
        if x == 0:
            return -math.inf
        return math.log(x) if base is None else math.log(x, base)

    return log


_MATH: dict[int, Callable[[float], float]] = {
    bc.MATH_EXP: lambda x: math.exp(x) if x < 88.0 else math.inf,
    bc.MATH_ROUND: _round,
    bc.MATH_FLOOR: lambda x: float(math.floor(x)) if math.isfinite(x) else x,
    bc.MATH_CEIL: lambda x: float(math.ceil(x)) if math.isfinite(x) else x,
    bc.MATH_ABS: abs,
    bc.MATH_NEGATE: lambda x: -x,
    bc.MATH_SQRT: lambda x: math.sqrt(x) if x >= 0 else math.nan,
    bc.MATH_LOG: _log(10.0),
    bc.MATH_LN: _log(None),
}


@_op(bc.OP_MATH)
def _math(f: _Frame, c: _Context) -> None:
    cmd = f.sub()
    if cmd not in _MATH:
        raise VMError(f"opMath sub-command 0x{cmd:02X} is not supported by the fake brick")
    f.out("F", _MATH[cmd](f.read("F")))


# -- outputs --------------------------------------------------------------------------------------
def _layer_nos(f: _Frame) -> int:
    layer = f.integer("8")
    if layer != 0:
        raise VMError(f"layer {layer}: the fake is a single brick (layer 0), not a daisy chain")
    nos = f.integer("8")
    if not 0 <= nos <= 15:
        raise VMError(f"output bit field {nos} is not in 0..15")
    return nos


def _layer_no(f: _Frame) -> int:
    layer = f.integer("8")
    if layer != 0:
        raise VMError(f"layer {layer}: the fake is a single brick (layer 0), not a daisy chain")
    no = f.integer("8")
    if not 0 <= no <= 3:
        raise VMError(f"output number {no} is not in 0..3")
    return no


def _percent(value: int, what: str) -> int:
    if not -100 <= value <= 100:
        raise VMError(f"{what} {value} is not in -100..100")
    return value


@_op(bc.OP_OUTPUT_RESET)
def _reset(f: _Frame, c: _Context) -> None:
    c.brick.reset_count(_layer_nos(f))


@_op(bc.OP_OUTPUT_STOP)
def _stop(f: _Frame, c: _Context) -> None:
    nos = _layer_nos(f)
    c.brick.stop(nos, brake=f.integer("8") != 0)


@_op(bc.OP_OUTPUT_POWER)
def _power(f: _Frame, c: _Context) -> None:
    nos = _layer_nos(f)
    c.brick.set_target(nos, _percent(f.integer("8"), "power"), regulated=False)


@_op(bc.OP_OUTPUT_SPEED)
def _speed(f: _Frame, c: _Context) -> None:
    nos = _layer_nos(f)
    c.brick.set_target(nos, _percent(f.integer("8"), "speed"), regulated=True)


@_op(bc.OP_OUTPUT_START)
def _start(f: _Frame, c: _Context) -> None:
    c.brick.start(_layer_nos(f))


@_op(bc.OP_OUTPUT_POLARITY)
def _polarity(f: _Frame, c: _Context) -> None:
    nos = _layer_nos(f)
    pol = f.integer("8")
    if pol not in (-1, 0, 1):
        raise VMError(f"polarity {pol} is not -1, 0 (toggle) or 1")
    c.brick.set_polarity(nos, pol)


@_op(bc.OP_OUTPUT_READ)
def _output_read(f: _Frame, c: _Context) -> None:
    no = _layer_no(f)
    speed, count = c.brick.output_read(no)
    f.out("8", speed)
    f.out("32", count)


@_op(bc.OP_OUTPUT_TEST)
def _test(f: _Frame, c: _Context) -> None:
    nos = _layer_nos(f)
    f.out("8", 1 if c.brick.busy(nos) else 0)


@_op(bc.OP_OUTPUT_READY)
def _ready(f: _Frame, c: _Context) -> None:
    nos = _layer_nos(f)
    c.wait(lambda: not c.brick.busy(nos), 600.0)


def _profiled(unit: str, regulated: bool) -> _Handler:
    def handler(f: _Frame, c: _Context) -> None:
        nos = _layer_nos(f)
        target = _percent(f.integer("8"), "speed" if regulated else "power")
        steps = (f.integer("32"), f.integer("32"), f.integer("32"))
        brake = f.integer("8") != 0
        if min(steps) < 0:
            what = "step counts" if unit == "deg" else "times (ms)"
            raise VMError(f"{what} must be >= 0, got {list(steps)}")
        c.brick.profiled_move(nos, target, steps, unit=unit, regulated=regulated, brake=brake)

    return handler


_HANDLERS[bc.OP_OUTPUT_STEP_POWER] = _profiled("deg", regulated=False)
_HANDLERS[bc.OP_OUTPUT_TIME_POWER] = _profiled("ms", regulated=False)
_HANDLERS[bc.OP_OUTPUT_STEP_SPEED] = _profiled("deg", regulated=True)
_HANDLERS[bc.OP_OUTPUT_TIME_SPEED] = _profiled("ms", regulated=True)


@_op(bc.OP_OUTPUT_CLR_COUNT)
def _clr_count(f: _Frame, c: _Context) -> None:
    c.brick.clear_count(_layer_nos(f))


@_op(bc.OP_OUTPUT_GET_COUNT)
def _get_count(f: _Frame, c: _Context) -> None:
    no = _layer_no(f)
    motor = c.brick.motor(no)
    if motor is None:
        raise VMError(f"no motor on output {no}")
    f.out("32", round(motor.tacho))


# -- inputs ---------------------------------------------------------------------------------------
def _input(f: _Frame) -> int:
    layer = f.integer("8")
    if layer != 0:
        raise VMError(f"layer {layer}: the fake is a single brick (layer 0), not a daisy chain")
    return f.integer("8")


def _sense(c: _Context, no: int, mode: int, form: str) -> float:
    kind = c.brick.device_type(no)
    if kind not in (LARGE, MEDIUM, ULTRASONIC):
        raise VMError(f"nothing to read on input {no} (type {kind})")
    try:
        return c.brick.sense(no, mode, form)
    except KeyError as exc:
        raise VMError(str(exc.args[0])) from None


@_op(bc.OP_INPUT_DEVICE)
def _input_device(f: _Frame, c: _Context) -> None:
    cmd = f.sub()
    if cmd == bc.INPUT_GET_TYPEMODE:
        no = _input(f)
        f.out("8", c.brick.device_type(no))
        f.out("8", c.brick.device_mode(no))
        return
    if cmd in (bc.INPUT_READY_SI, bc.INPUT_READY_RAW, bc.INPUT_READY_PCT):
        no = _input(f)
        f.integer("8")  # TYPE: 0 = keep; ev3-dc reads the EV3 ultrasonic (30) as type 5
        mode = f.integer("8")
        values = f.integer("8")
        if not 1 <= values <= 8:
            raise VMError(f"VALUES {values} is not in 1..8")
        form = {bc.INPUT_READY_SI: "si", bc.INPUT_READY_RAW: "raw"}.get(cmd, "pct")
        first = _sense(c, no, mode, form)
        for k in range(values):
            if form == "si":
                f.out("F", first if k == 0 else math.nan)
            else:
                f.out("32", round(first) if k == 0 else _NAN["32"])
        return
    raise VMError(f"opInput_Device sub-command 0x{cmd:02X} is not supported by the fake brick")


@_op(bc.OP_INPUT_READSI)
def _read_si(f: _Frame, c: _Context) -> None:
    no = _input(f)
    f.integer("8")  # TYPE
    mode = f.integer("8")
    f.out("F", _sense(c, no, mode, "si"))


# -- brick information ----------------------------------------------------------------------------
@_op(bc.OP_MEMORY_USAGE)
def _memory(f: _Frame, c: _Context) -> None:
    f.out("32", c.info.mem_total_kb)
    f.out("32", c.info.mem_free_kb)


@_op(bc.OP_INFO)
def _info(f: _Frame, c: _Context) -> None:
    cmd = f.sub()
    if cmd == bc.INFO_GET_VOLUME:
        f.out("8", c.info.volume)
    elif cmd == bc.INFO_GET_MINUTES:
        f.out("8", c.info.sleep_minutes)
    elif cmd == bc.INFO_SET_VOLUME:
        c.info.volume = max(0, min(100, f.integer("8")))
    elif cmd == bc.INFO_SET_MINUTES:
        c.info.sleep_minutes = max(0, min(120, f.integer("8")))
    else:
        raise VMError(f"opInfo sub-command 0x{cmd:02X} is not supported by the fake brick")


@_op(bc.OP_COM_GET)
def _com_get(f: _Frame, c: _Context) -> None:
    cmd = f.sub()
    if cmd == bc.COM_GET_BRICKNAME:
        f.out_text(f.integer("8"), c.info.name)
    elif cmd == bc.COM_GET_NETWORK:
        f.integer("8")  # hardware
        length = f.integer("8")
        f.out_text(length, "fake-network")
        f.out_text(length, c.info.serial.lower())
        f.out_text(length, c.info.ip)
    else:
        raise VMError(f"opCom_Get sub-command 0x{cmd:02X} is not supported by the fake brick")


@_op(bc.OP_COM_SET)
def _com_set(f: _Frame, c: _Context) -> None:
    cmd = f.sub()
    if cmd != bc.COM_SET_BRICKNAME:
        raise VMError(f"opCom_Set sub-command 0x{cmd:02X} is not supported by the fake brick")
    p = f.param()
    if p.kind != "string" or not isinstance(p.value, str) or not p.value:
        raise VMError(f"SET_BRICKNAME needs a non-empty string, got {p}")
    c.info.name = p.value[:12]


_TEXTS: dict[int, Callable[[BrickInfo], str]] = {
    bc.UI_GET_OS_VERS: lambda i: i.os_version,
    bc.UI_GET_HW_VERS: lambda i: i.hw_version,
    bc.UI_GET_FW_VERS: lambda i: i.fw_version,
    bc.UI_GET_OS_BUILD: lambda i: i.os_build,
    bc.UI_GET_FW_BUILD: lambda i: i.fw_build,
}


@_op(bc.OP_UI_READ)
def _ui_read(f: _Frame, c: _Context) -> None:
    cmd = f.sub()
    if cmd in _TEXTS:
        f.out_text(f.integer("8"), _TEXTS[cmd](c.info))
    elif cmd == bc.UI_GET_VBATT:
        f.out("F", c.info.volts)
    elif cmd == bc.UI_GET_IBATT:
        f.out("F", c.info.amps)
    elif cmd == bc.UI_GET_LBATT:
        f.out("8", c.info.battery_percent)
    else:
        raise VMError(f"opUI_Read sub-command 0x{cmd:02X} is not supported by the fake brick")


# -- running a frame ------------------------------------------------------------------------------
def _advance_wait(brick: FakePusherBrick) -> Wait:
    """Without a server: let the body's own time run (in 10 ms steps)."""

    def wait(done: Callable[[], bool], limit_s: float) -> None:
        waited = 0.0
        while not done() and waited < limit_s:
            brick.advance(0.01)
            waited += 0.01

    return wait


def execute(
    ops: bytes,
    global_mem: int,
    brick: FakePusherBrick,
    info: BrickInfo,
    *,
    local_mem: int = 0,
    wait: Wait | None = None,
) -> bytes:
    """Run one frame's operations; return its global memory. Raises :class:`VMError`.

    ``wait`` lets brick time pass for opOutput_Ready (default: advance ``brick`` directly).
    """
    if not 0 <= global_mem <= MAX_GLOBAL:
        raise VMError(f"global memory of {global_mem} bytes is not in 0..{MAX_GLOBAL}")
    if not 0 <= local_mem <= MAX_LOCAL:
        raise VMError(f"local memory of {local_mem} bytes is not in 0..{MAX_LOCAL}")
    if not ops:
        raise VMError("a direct command without operations")
    f = _Frame(ops, global_mem, local_mem)
    context = _Context(brick, info, wait if wait is not None else _advance_wait(brick))
    try:
        while f.i < len(ops):
            at = f.i
            op = ops[f.i]
            f.i += 1
            info.opcodes[op] = info.opcodes.get(op, 0) + 1
            handler = _HANDLERS.get(op)
            if handler is None:
                raise VMError(f"opcode 0x{op:02X} is not supported by the fake brick (byte {at})")
            handler(f, context)
    except (ParamError, IndexError, struct.error, OverflowError) as exc:
        raise VMError(f"malformed frame at byte {f.i}: {exc}") from None
    return bytes(f.mem["global"])
