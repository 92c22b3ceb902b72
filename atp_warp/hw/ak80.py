"""CubeMars AK80-64 in MIT ("force control") mode: the CAN frames of the cable-joint motors J3..J5.

Source: CubeMars *AK Series Actuator Driver Manual* V1.0.8, §5.3 "MIT power mode communication protocol"
(pp. 48–51): the special frames, the receive/send data tables (p. 49), the AK80-64 ranges (p. 50) and the
sample routines ``pack_cmd`` / ``unpack_reply`` / ``float_to_uint`` / ``uint_to_float`` (pp. 50–51). CAN runs at
1 Mbit/s, standard 11-bit identifiers.

Special frames (DLC 8, sent to the motor's ID): enter motor-control mode ``FF FF FF FF FF FF FF FC``, exit
``… FD``, set the current position as zero ``… FE``.

Command (to the motor ID, DLC 8), big-endian bit fields — p 16 bit, v, Kp, Kd, τ 12 bit each::

    DATA[0] = p[15:8]            DATA[1] = p[7:0]
    DATA[2] = v[11:4]            DATA[3] = v[3:0] << 4 | kp[11:8]
    DATA[4] = kp[7:0]            DATA[5] = kd[11:4]
    DATA[6] = kd[3:0] << 4 | t[11:8]          DATA[7] = t[7:0]

**The byte-6 slip.** The manual's sample ``pack_cmd`` (p. 51) writes
``msg->data[6] = ((kd_int&0xF)<<4)|(kp_int>>8);`` — it ORs the *Kp* high nibble where the table on p. 49 (and
the MIT Cheetah reference code the firmware descends from) puts the *torque* high nibble. Correct, and what
:func:`pack_command` writes: ``DATA[6] = ((kd_int & 0xF) << 4) | ((t_int >> 8) & 0xF)``. The slip is dangerous:
with Kp = 0 (pure torque control, as here) the torque's top nibble becomes 0, so a 0 N m command
(t_int = 0x7FF) is received as t_int = 0x0FF ≈ −126 N m. :func:`pack_command_manual_slip` reproduces the slip
for the tests only.

**float ↔ uint.** :func:`float_to_uint` clamps to [x_min, x_max] and truncates ``(x − x_min)·(2^bits − 1)/span``
(C's ``(int)`` cast); :func:`uint_to_float` is its inverse ``x_int·span/(2^bits − 1) + x_min``. The manual's
``float_to_uint`` multiplies by ``(1<<bits)/span`` (p. 51), which maps x_max to 2^bits — one past the field
(for τ = +144 N m, t_int = 0x1000 spills into the Kd nibble of DATA[6]); we use 2^bits − 1 as its own
``uint_to_float`` and the MIT Cheetah code do, so both ends are representable and round trips are exact to one
LSB. Truncation means a decoded value is within one LSB *below* the commanded one (τ LSB = 288/4095 ≈ 0.0703 N m;
0 N m is sent as 2047 → −0.0352 N m: 12-bit MIT mode has no exact zero).

Reply (the manual: identifier "0X00 + Drive ID", i.e. the master ID 0x000 with the driver ID in DATA[0]; the
reply ID is configurable in ``configs/hw.yaml``)::

    DATA[0] = driver ID          DATA[1..2] = p[15:0]
    DATA[3] = v[11:4]            DATA[4] = v[3:0] << 4 | t[11:8]        DATA[5] = t[7:0]
    DATA[6] = motor temperature  DATA[7] = error code

p. 49 states "DLC: 6 bytes" above a table with 8 data fields (firmware differs); :func:`unpack_reply` accepts
DLC 6 (no temperature/error) and DLC 8; the router turns a 6-byte reply into the latched fault
``NO_ERROR_BYTE`` (the safety layer cannot see that motor's faults: run only firmware that sends 8). The manual gives no scale for the temperature byte; the servo-mode
routine (§5.2, p. 40) reads ``Data[6]`` directly as °C, so we read it as a signed byte in °C. Any non-zero error
byte is a motor fault; :data:`FAULT_NAMES` are the manual's fault enum (§5.2, p. 42 — V1.0.8 lists no separate
MIT-mode codes). The reply carries torque (the table's "current") on the ±144 N m range, like the command.

Nothing here raises on received data: :func:`unpack_reply` returns ``None`` for a frame it cannot accept and the
caller counts it (:mod:`.interface`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

P_MIN, P_MAX = -12.5, 12.5  # rad (output shaft)
V_MIN, V_MAX = -8.0, 8.0  # rad/s
T_MIN, T_MAX = -144.0, 144.0  # N m
KP_MIN, KP_MAX = 0.0, 500.0  # N m/rad
KD_MIN, KD_MAX = 0.0, 5.0  # N m s/rad
T_LSB = (T_MAX - T_MIN) / 4095.0  # N m per torque code

ENTER = bytes([0xFF] * 7 + [0xFC])
EXIT = bytes([0xFF] * 7 + [0xFD])
ZERO = bytes([0xFF] * 7 + [0xFE])
SPECIAL = {ENTER: "enter", EXIT: "exit", ZERO: "zero"}

FAULT_NAMES = {
    0: "none", 1: "over_voltage", 2: "under_voltage", 3: "drv", 4: "abs_over_current", 5: "over_temp_fet",
    6: "over_temp_motor", 7: "gate_driver_over_voltage", 8: "gate_driver_under_voltage", 9: "mcu_under_voltage",
    10: "booting_from_watchdog_reset",
    -1: "no_error_byte (a 6-byte reply: its faults cannot be seen)",  # NO_ERROR_BYTE, set by the router
}
NO_ERROR_BYTE = -1


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Clamp x to [x_min, x_max] and map it onto 0 .. 2^bits − 1 by truncation (module docstring).

    A non-finite x raises ValueError: the safety layer never hands one to the codec.
    """
    if not math.isfinite(x):
        raise ValueError(f"float_to_uint: non-finite value {x!r}")
    x = x_min if x < x_min else x_max if x > x_max else x
    top = (1 << bits) - 1
    return min(int((x - x_min) * top / (x_max - x_min)), top)


def uint_to_float(x_int: int, x_min: float, x_max: float, bits: int) -> float:
    """Inverse of :func:`float_to_uint`: x_int · span / (2^bits − 1) + x_min."""
    return x_int * (x_max - x_min) / ((1 << bits) - 1) + x_min


class MitCommand(NamedTuple):
    """One MIT-mode command: τ = Kp (p_des − p) + Kd (v_des − v) + τ_ff at the motor's output shaft."""

    p_des: float  # rad
    v_des: float  # rad/s
    kp: float  # N m/rad
    kd: float  # N m s/rad
    t_ff: float  # N m


class MitReply(NamedTuple):
    """One decoded reply; ``temperature_c`` / ``error`` are None for a DLC-6 reply."""

    motor_id: int
    p: float  # rad
    v: float  # rad/s
    t: float  # N m
    temperature_c: int | None
    error: int | None


def command_ints(cmd: MitCommand) -> tuple[int, int, int, int, int]:
    """(p_int 16 bit, v_int, kp_int, kd_int, t_int 12 bit) of a command, clamped to the AK80-64 ranges."""
    return (float_to_uint(cmd.p_des, P_MIN, P_MAX, 16), float_to_uint(cmd.v_des, V_MIN, V_MAX, 12),
            float_to_uint(cmd.kp, KP_MIN, KP_MAX, 12), float_to_uint(cmd.kd, KD_MIN, KD_MAX, 12),
            float_to_uint(cmd.t_ff, T_MIN, T_MAX, 12))


def pack_ints(p_int: int, v_int: int, kp_int: int, kd_int: int, t_int: int) -> bytes:
    """The 8 data bytes of a command from its integer fields (table of p. 49, byte 6 done right)."""
    return bytes((
        (p_int >> 8) & 0xFF, p_int & 0xFF,
        (v_int >> 4) & 0xFF, ((v_int & 0xF) << 4) | ((kp_int >> 8) & 0xF),
        kp_int & 0xFF, (kd_int >> 4) & 0xFF,
        ((kd_int & 0xF) << 4) | ((t_int >> 8) & 0xF), t_int & 0xFF,
    ))


def pack_command(cmd: MitCommand) -> bytes:
    """The 8 data bytes of an MIT command (values clamped to the AK80-64 ranges)."""
    return pack_ints(*command_ints(cmd))


def pack_command_manual_slip(cmd: MitCommand) -> bytes:
    """The manual's sample ``pack_cmd`` *with* its byte-6 slip (kp_int >> 8 for t_int >> 8). Tests only."""
    p_int, v_int, kp_int, kd_int, t_int = command_ints(cmd)
    data = bytearray(pack_ints(p_int, v_int, kp_int, kd_int, t_int))
    data[6] = ((kd_int & 0xF) << 4) | (kp_int >> 8)
    return bytes(data)


def unpack_command_ints(data: bytes) -> tuple[int, int, int, int, int] | None:
    """The integer fields of an 8-byte command (the motor side: the virtual device), None if not 8 bytes."""
    if len(data) != 8:
        return None
    d = data
    return ((d[0] << 8) | d[1], (d[2] << 4) | (d[3] >> 4), ((d[3] & 0xF) << 8) | d[4],
            (d[5] << 4) | (d[6] >> 4), ((d[6] & 0xF) << 8) | d[7])


def unpack_command(data: bytes) -> MitCommand | None:
    """Decode a command frame as the motor does; None for a special frame or a wrong length."""
    if bytes(data) in SPECIAL:
        return None
    ints = unpack_command_ints(data)
    if ints is None:
        return None
    p, v, kp, kd, t = ints
    return MitCommand(uint_to_float(p, P_MIN, P_MAX, 16), uint_to_float(v, V_MIN, V_MAX, 12),
                      uint_to_float(kp, KP_MIN, KP_MAX, 12), uint_to_float(kd, KD_MIN, KD_MAX, 12),
                      uint_to_float(t, T_MIN, T_MAX, 12))


def pack_reply(motor_id: int, p: float, v: float, t: float, temperature_c: int | None = 25,
               error: int | None = 0) -> bytes:
    """A reply frame as the motor sends it (the virtual device): 8 bytes, or 6 when temperature is None."""
    p_int = float_to_uint(p, P_MIN, P_MAX, 16)
    v_int = float_to_uint(v, V_MIN, V_MAX, 12)
    t_int = float_to_uint(t, T_MIN, T_MAX, 12)
    head = bytes((motor_id & 0xFF, p_int >> 8, p_int & 0xFF, v_int >> 4, ((v_int & 0xF) << 4) | (t_int >> 8),
                  t_int & 0xFF))
    if temperature_c is None:
        return head
    return head + bytes((int(temperature_c) & 0xFF, int(error or 0) & 0xFF))


def unpack_reply(data: bytes) -> MitReply | None:
    """Decode a reply (DLC 6 or 8); None for any other length (the caller counts the rejection)."""
    n = len(data)
    if n not in (6, 8):
        return None
    d = data
    p = uint_to_float((d[1] << 8) | d[2], P_MIN, P_MAX, 16)
    v = uint_to_float((d[3] << 4) | (d[4] >> 4), V_MIN, V_MAX, 12)
    t = uint_to_float(((d[4] & 0xF) << 8) | d[5], T_MIN, T_MAX, 12)
    if n == 6:
        return MitReply(d[0], p, v, t, None, None)
    temp = d[6] - 256 if d[6] > 127 else d[6]
    return MitReply(d[0], p, v, t, temp, d[7])


def torque_code_within(t_ff: float, limit: float) -> int:
    """The torque code nearest to t_ff whose *decoded* value lies in [−limit, limit] (limit ≥ one LSB).

    Truncation can put a decoded −limit one LSB beyond it; the safety layer sends this code instead.
    """
    t_int = float_to_uint(t_ff, T_MIN, T_MAX, 12)
    while uint_to_float(t_int, T_MIN, T_MAX, 12) > limit and t_int > 0:
        t_int -= 1
    while uint_to_float(t_int, T_MIN, T_MAX, 12) < -limit and t_int < 4095:
        t_int += 1
    return t_int
