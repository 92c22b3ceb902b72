"""Lockstep test rig: the driver and the virtual device on virtual buses under a :class:`~.driver.SimClock`,
plus a *monitor* — a third bus on every channel — that decodes every frame the driver puts on the bus.

The monitor is what the fault-injection tests assert on: it sees the bytes on the wire, independently of the
driver's own bookkeeping. Each :class:`SentFrame` carries the simulated time of the cycle that sent it, the
joint, the kind (``mit`` AK80 command, ``special`` enter/exit/zero, ``dd`` direct-drive torque, ``dd_raw``
enable/disable) and the decoded joint-side feed-forward torque (AK80: sign · τ_ff · ratio; Kp, Kd are kept).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import ak80
from .driver import Driver, SimClock, open_buses
from .hwconfig import HwConfig, load_hw


@dataclasses.dataclass(frozen=True)
class SentFrame:
    t: float
    joint: str
    kind: str  # mit | special | dd | dd_raw
    torque_nm: float  # joint side (0 for special / dd_raw)
    kp: float = 0.0
    kd: float = 0.0
    data: bytes = b""


class Monitor:
    """Decode the driver's frames seen on the buses (module docstring)."""

    def __init__(self, cfg: HwConfig, channels: dict[str, str]):
        self.cfg = cfg
        self.buses = open_buses(cfg, "virtual", channels)
        self.frames: list[SentFrame] = []
        self._ak = {m.can_id: m for m in cfg.motors}
        self._dd = {}
        for d in cfg.direct_drive:
            self._dd[(d.bus, d.command.can_id)] = d
            for f in (d.enable, d.disable):
                if f:
                    self._dd[(d.bus, f[0])] = d

    def drain(self, t: float) -> list[SentFrame]:
        out = []
        for name, bus in self.buses.items():
            while (msg := bus.recv(0.0)) is not None:
                data = bytes(msg.data)
                m = self._ak.get(msg.arbitration_id) if name == self.cfg.ak80_bus else None
                if m is not None:
                    if data in ak80.SPECIAL:
                        out.append(SentFrame(t, m.joint, "special", 0.0, data=data))
                    else:
                        c = ak80.unpack_command(data)
                        out.append(SentFrame(t, m.joint, "mit", m.sign * c.t_ff * m.ratio, c.kp, c.kd, data))
                    continue
                d = self._dd.get((name, msg.arbitration_id))
                if d is None:
                    continue  # a device frame
                if any(f is not None and (msg.arbitration_id, data) == (f[0], bytes(f[1])) for f in (d.enable, d.disable)):
                    out.append(SentFrame(t, d.joint, "dd_raw", 0.0, data=data))
                elif len(data) != d.command.dlc:  # neither a command nor enable / disable: fails every limit check
                    out.append(SentFrame(t, d.joint, "dd", math.inf, data=data))
                else:  # the torque as the module reads it, outside its field's range too (a limit check sees it)
                    out.append(SentFrame(t, d.joint, "dd", d.sign * d.command.field("torque_nm").decode(data), data=data))
        self.frames += out
        return out

    def torque(self, joint: str) -> np.ndarray:
        """[n, 2] (t, joint torque) of the torque commands to ``joint``."""
        rows = [(f.t, f.torque_nm) for f in self.frames if f.joint == joint and f.kind in ("mit", "dd")]
        return np.array(rows).reshape(-1, 2)

    def close(self) -> None:
        for b in self.buses.values():
            b.shutdown()


class Rig:
    """Driver + :class:`~.virtual_device.VirtualExo` + :class:`Monitor` in lockstep.

    controller: ``"default"`` builds a :class:`~.stack.FastController` with the configured gain set (not
    condition-checked: the tests check the hardware layer, :func:`~.safety.startup_checks` checks gains), or any
    object with ``step(state, tau_d)``/``reset()``, or None (the driver then commands zero).
    """

    def __init__(self, cfg: HwConfig | None = None, controller="default", lane=None, injector=None, clip=None,
                 device_kw: dict | None = None):
        from .virtual_device import VirtualExo

        self.cfg = cfg = cfg or load_hw()
        self.device = VirtualExo(cfg, injector=injector, clip=clip, **(device_kw or {}))
        self.buses = open_buses(cfg, "virtual", self.device.channels)
        self.monitor = Monitor(cfg, self.device.channels)
        if controller == "default":
            from atp_warp.control.passivity.gains import load_gains, load_tanks
            from atp_warp.sim.exo.model import default_params

            from .stack import FastController

            controller = FastController(default_params(), load_gains(cfg.controller_set, cfg.controller_config),
                                        load_tanks(cfg.tanks_config), cfg.period_s)
        self.driver = Driver(cfg, self.buses, controller, lane)
        self.modes: list[tuple[float, str]] = []
        self.sent: list[tuple[float, np.ndarray]] = []
        self.hooks = []  # callables hook(k, t, rig) run after each cycle

    def _on_cycle(self, k: int, t: float, sent: np.ndarray) -> None:
        self.monitor.drain(t)
        self.modes.append((t, self.driver.safety.mode.name))
        self.sent.append((t, sent.copy()))
        for h in self.hooks:
            h(k, t, self)

    def run(self, seconds: float):
        """Run in lockstep for ``seconds`` of simulated time (ends with the driver's shutdown frames)."""
        stats = self.driver.run(seconds, SimClock(on_advance=self.device.advance_to), on_cycle=self._on_cycle)
        self.monitor.drain(self.modes[-1][0] if self.modes else 0.0)
        return stats

    def mode_at(self, t: float) -> str:
        for tt, m in self.modes:
            if tt >= t - 1e-9:
                return m
        return self.modes[-1][1]

    def close(self) -> None:
        self.device.close()
        self.monitor.close()
        for b in self.buses.values():
            b.shutdown()
