"""The fake brick's direct-command interpreter: the opcodes the adapter and ``ev3-dc`` use.

:func:`execute` runs the operations of one frame against a :class:`FakePusherBrick` and fills
the frame's global memory (the reply). Supported: opNop; opInput_Device GET_TYPEMODE,
READY_SI and READY_RAW; opInput_ReadSI; opOutput_Reset, _Stop, _Start, _Test, _Step_Speed,
_Step_Power, _Clr_Count, _Get_Count; and what ``ev3-dc``'s introspection and battery read ask:
opMemory_Usage, opInfo GET_VOLUME/GET_MINUTES, opCom_Get GET_BRICKNAME/GET_NETWORK, opUI_Read
GET_VBATT/GET_IBATT/GET_LBATT and the version strings. Anything else is an error (the reply
says so and :attr:`BrickInfo.errors` records it), so a frame the fake does not know never
passes silently.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from sensorimotor.adapters.ev3 import bytecodes as bc
from sensorimotor.adapters.ev3.bytecodes import Param, ParamError, read_param
from sensorimotor.adapters.ev3.physics import LARGE, MEDIUM, ULTRASONIC, FakePusherBrick

__all__ = ["BrickInfo", "VMError", "execute"]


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


class _Frame:
    """Reads parameters of one frame and writes its global memory."""

    def __init__(self, ops: bytes, global_mem: int) -> None:
        self.ops = ops
        self.i = 0
        self.mem = bytearray(global_mem)

    def param(self) -> Param:
        p, self.i = read_param(self.ops, self.i)
        return p

    def value(self) -> int:
        p = self.param()
        if p.kind != "const" or not isinstance(p.value, int):
            raise VMError(f"expected a constant at byte {self.i}, got {p}")
        return p.value

    def out(self) -> int:
        """An output parameter: a global variable's offset."""
        p = self.param()
        if p.kind != "global" or not isinstance(p.value, int):
            raise VMError(f"expected a global variable at byte {self.i}, got {p}")
        return p.value

    def put(self, offset: int, fmt: str, *values: float | int | bytes) -> None:
        data = struct.pack(fmt, *values)
        if offset + len(data) > len(self.mem):
            raise VMError(
                f"writes {len(data)} bytes at {offset}, global memory has {len(self.mem)}"
            )
        self.mem[offset : offset + len(data)] = data

    def put_text(self, offset: int, length: int, text: str) -> None:
        raw = text.encode()[: max(0, length - 1)]
        self.put(offset, f"{length}s", raw.ljust(length, b"\x00"))


def _input_device(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    cmd = f.ops[f.i]
    f.i += 1
    if cmd == bc.INPUT_GET_TYPEMODE:
        f.value()  # layer
        no = f.value()
        type_at, mode_at = f.out(), f.out()
        f.put(type_at, "<B", brick.device_type(no))
        f.put(mode_at, "<B", 0)
        return
    if cmd in (bc.INPUT_READY_SI, bc.INPUT_READY_RAW):
        f.value()  # layer
        no, kind, mode, values = f.value(), f.value(), f.value(), f.value()
        outs = [f.out() for _ in range(values)]
        value = _read_input(brick, no, kind, mode)
        for at in outs:
            if cmd == bc.INPUT_READY_SI:
                f.put(at, "<f", value)
            else:  # raw: whole cm for the ultrasonic (as ev3-dc reads it), degrees for motors
                f.put(at, "<i", round(value))
        return
    raise VMError(f"opInput_Device sub-command 0x{cmd:02X} is not supported")


def _read_input(brick: FakePusherBrick, no: int, kind: int, mode: int) -> float:
    actual = brick.device_type(no)
    if actual not in (LARGE, MEDIUM, ULTRASONIC):
        raise VMError(f"nothing to read on input {no} (type {actual})")
    # TYPE is not checked: ev3-dc reads the EV3 ultrasonic (type 30) with TYPE 5, and real
    # bricks answer it
    if mode != 0:
        raise VMError(f"input {no}: only mode 0 is supported, got {mode}")
    return brick.read(no)


def _read_si(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    f.value()  # layer
    no, kind, mode = f.value(), f.value(), f.value()
    f.put(f.out(), "<f", _read_input(brick, no, kind, mode))


def _output(f: _Frame, brick: FakePusherBrick, op: int) -> None:
    f.value()  # layer
    nos = f.value()
    if not 0 <= nos <= 15:
        raise VMError(f"output bit field {nos} is not in 0..15")
    if op == bc.OP_OUTPUT_STOP:
        f.value()  # brake
        brick.stop(nos)
    elif op == bc.OP_OUTPUT_TEST:
        f.put(f.out(), "<B", 1 if brick.busy(nos) else 0)
    elif op in (bc.OP_OUTPUT_STEP_SPEED, bc.OP_OUTPUT_STEP_POWER):
        speed = f.value()
        steps = [f.value() for _ in range(3)]
        f.value()  # brake
        if min(steps) < 0:
            raise VMError(f"step counts must be >= 0, got {steps}")
        brick.step_move(nos, speed, sum(steps))
    elif op == bc.OP_OUTPUT_CLR_COUNT:
        brick.clear_count(nos)
    # opOutput_Reset and opOutput_Start: a step move is running from the moment it is set


def _get_count(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    f.value()  # layer
    no = f.value()
    port = "ABCD"[no] if 0 <= no < 4 else ""
    motor = brick.motors.get(port)
    if motor is None:
        raise VMError(f"no motor on output {no}")
    f.put(f.out(), "<i", round(motor.tacho))


def _memory(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    f.put(f.out(), "<i", info.mem_total_kb)
    f.put(f.out(), "<i", info.mem_free_kb)


def _info(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    cmd = f.ops[f.i]
    f.i += 1
    if cmd == bc.INFO_GET_VOLUME:
        f.put(f.out(), "<B", info.volume)
    elif cmd == bc.INFO_GET_MINUTES:
        f.put(f.out(), "<B", info.sleep_minutes)
    else:
        raise VMError(f"opInfo sub-command 0x{cmd:02X} is not supported")


def _com_get(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    cmd = f.ops[f.i]
    f.i += 1
    if cmd == bc.COM_GET_BRICKNAME:
        length = f.value()
        f.put_text(f.out(), length, info.name)
    elif cmd == bc.COM_GET_NETWORK:
        f.value()  # hardware
        length = f.value()
        name_at, mac_at, ip_at = f.out(), f.out(), f.out()
        f.put_text(name_at, length, "fake-network")
        f.put_text(mac_at, length, info.serial.lower())
        f.put_text(ip_at, length, info.ip)
    else:
        raise VMError(f"opCom_Get sub-command 0x{cmd:02X} is not supported")


def _ui_read(f: _Frame, brick: FakePusherBrick, info: BrickInfo) -> None:
    cmd = f.ops[f.i]
    f.i += 1
    texts = {
        bc.UI_GET_OS_VERS: info.os_version,
        bc.UI_GET_HW_VERS: info.hw_version,
        bc.UI_GET_FW_VERS: info.fw_version,
        bc.UI_GET_OS_BUILD: info.os_build,
        bc.UI_GET_FW_BUILD: info.fw_build,
    }
    if cmd in texts:
        length = f.value()
        f.put_text(f.out(), length, texts[cmd])
    elif cmd == bc.UI_GET_VBATT:
        f.put(f.out(), "<f", info.volts)
    elif cmd == bc.UI_GET_IBATT:
        f.put(f.out(), "<f", info.amps)
    elif cmd == bc.UI_GET_LBATT:
        f.put(f.out(), "<B", info.battery_percent)
    else:
        raise VMError(f"opUI_Read sub-command 0x{cmd:02X} is not supported")


_Handler = Callable[[_Frame, FakePusherBrick, BrickInfo], None]
_HANDLERS: dict[int, _Handler] = {
    bc.OP_NOP: lambda f, b, i: None,
    bc.OP_INPUT_DEVICE: _input_device,
    bc.OP_INPUT_READSI: _read_si,
    bc.OP_OUTPUT_GET_COUNT: _get_count,
    bc.OP_MEMORY_USAGE: _memory,
    bc.OP_INFO: _info,
    bc.OP_COM_GET: _com_get,
    bc.OP_UI_READ: _ui_read,
}
_OUTPUTS = {
    bc.OP_OUTPUT_RESET,
    bc.OP_OUTPUT_STOP,
    bc.OP_OUTPUT_START,
    bc.OP_OUTPUT_TEST,
    bc.OP_OUTPUT_STEP_POWER,
    bc.OP_OUTPUT_STEP_SPEED,
    bc.OP_OUTPUT_CLR_COUNT,
}


def execute(ops: bytes, global_mem: int, brick: FakePusherBrick, info: BrickInfo) -> bytes:
    """Run one frame's operations; return its global memory. Raises :class:`VMError`."""
    f = _Frame(ops, global_mem)
    try:
        while f.i < len(ops):
            op = ops[f.i]
            f.i += 1
            info.opcodes[op] = info.opcodes.get(op, 0) + 1
            if op in _OUTPUTS:
                _output(f, brick, op)
            elif op in _HANDLERS:
                _HANDLERS[op](f, brick, info)
            else:
                raise VMError(f"opcode 0x{op:02X} is not supported by the fake brick")
    except (ParamError, IndexError, KeyError, struct.error) as exc:
        raise VMError(f"malformed frame at byte {f.i}: {exc}") from None
    return bytes(f.mem)
