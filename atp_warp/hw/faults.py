"""Fault injection on the virtual bus: what the device sends passes through a :class:`FaultInjector`.

Each :class:`Rule` matches frames by bus, identifier and a time window ``[t_start, t_end)`` and applies one
action to every ``every``-th match (or with probability ``prob``, seeded):

* ``drop``       the frame is lost
* ``delay``      the frame is held for ``delay_s`` and then delivered (in order, possibly several at once)
* ``duplicate``  the frame is delivered twice
* ``corrupt``    ``how``: ``dlc`` (one byte cut off), ``unknown_id`` (identifier 0x7FF), ``flip`` (bit
                 ``bit`` of the data flipped), ``garbage`` (all data bytes 0xFF), ``set`` (bytes of ``patch``
                 overwritten: raw values the device's own encoder would clamp, e.g. beyond a field's limits)

The device-level faults (a motor that stops answering, sensor spikes, motor error codes) live on the device
(:class:`~.virtual_device.VirtualExo`); :attr:`FaultInjector.applied` counts what each rule did.
"""

from __future__ import annotations

import dataclasses
import math
import random
from collections import Counter

import can


@dataclasses.dataclass
class Rule:
    action: str  # drop | delay | duplicate | corrupt
    can_id: int | None = None  # None: every identifier
    bus: str | None = None  # None: every bus
    t_start: float = 0.0
    t_end: float = math.inf
    every: int = 1
    prob: float | None = None
    delay_s: float = 0.0
    how: str = "flip"  # for corrupt
    bit: int = 0
    patch: dict | None = None  # for corrupt how="set": {byte index: value}
    name: str = ""

    def __post_init__(self):
        if self.action not in ("drop", "delay", "duplicate", "corrupt"):
            raise ValueError(f"unknown fault action {self.action!r}")
        if self.how not in ("dlc", "unknown_id", "flip", "garbage", "set"):
            raise ValueError(f"unknown corruption {self.how!r}")
        self.name = self.name or f"{self.action}:{self.can_id if self.can_id is not None else '*'}"


def corrupt(msg: can.Message, how: str, bit: int = 0, patch: dict | None = None) -> can.Message:
    """A corrupted copy of msg (see module docstring)."""
    data = bytearray(msg.data)
    cid = msg.arbitration_id
    if how == "dlc":
        data = data[:-1] if data else bytearray(b"\x00")
    elif how == "unknown_id":
        cid = 0x7FF
    elif how == "flip" and data:
        data[(bit // 8) % len(data)] ^= 1 << (bit % 8)
    elif how == "garbage":
        data = bytearray(b"\xff" * len(data))
    elif how == "set":
        for i, v in (patch or {}).items():
            data[i] = v
    return can.Message(arbitration_id=cid, data=bytes(data), is_extended_id=msg.is_extended_id)


class FaultInjector:
    """Apply :class:`Rule` s to outgoing frames (first matching rule wins); holds delayed frames."""

    def __init__(self, rules: list[Rule] | None = None, seed: int = 0):
        self.rules = list(rules or [])
        self.rng = random.Random(seed)
        self._count = Counter()
        self.applied: Counter[str] = Counter()
        self._held: list[tuple[float, int, str, can.Message]] = []
        self._seq = 0

    def _match(self, rule: Rule, bus: str, msg: can.Message, t: float) -> bool:
        if rule.bus is not None and rule.bus != bus:
            return False
        if rule.can_id is not None and rule.can_id != msg.arbitration_id:
            return False
        if not rule.t_start <= t < rule.t_end:
            return False
        self._count[rule.name] += 1
        if rule.prob is not None:
            return self.rng.random() < rule.prob
        return (self._count[rule.name] - 1) % rule.every == 0

    def process(self, bus: str, msg: can.Message, t: float) -> list[can.Message]:
        """The frames to put on ``bus`` now for one frame the device wants to send at time t."""
        for rule in self.rules:
            if self._match(rule, bus, msg, t):
                self.applied[rule.name] += 1
                if rule.action == "drop":
                    return []
                if rule.action == "duplicate":
                    return [msg, msg]
                if rule.action == "corrupt":
                    return [corrupt(msg, rule.how, rule.bit, rule.patch)]
                self._seq += 1
                self._held.append((t + rule.delay_s, self._seq, bus, msg))
                return []
        return [msg]

    def due(self, t: float) -> list[tuple[str, can.Message]]:
        """Delayed frames whose time has come (in the order they were sent)."""
        if not self._held:
            return []
        ready = sorted(x for x in self._held if x[0] <= t + 1e-12)
        self._held = [x for x in self._held if x[0] > t + 1e-12]
        return [(bus, msg) for _, _, bus, msg in ready]
