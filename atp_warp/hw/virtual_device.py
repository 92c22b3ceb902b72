"""A virtual exoskeleton behind virtual CAN buses, speaking the same frames as the real one.

:class:`VirtualExo` holds one exoskeleton (:class:`~atp_warp.sim.exo.dynamics_warp.ExoBatch` with one world on
Warp's CPU device, RK4 at 1 kHz, joint friction of ``configs/exo.yaml``) and a simulated wearer: the wearer's
arm follows a library clip (``virtual.motion`` of ``configs/hw.yaml``, default ``synthetic/elbow_flexion``)
mapped to exo joints by the kinematic map, q_w = f(q_h), and is coupled to the exo through the cuffs,
τ_e = K_c (q_w − q) + D_c (q̇_w − q̇) (joint space; J5 has no wearer counterpart, q_w5 = 0).

Per device tick (1 ms): take the commands received since the last tick — AK80-64 MIT frames (the motor applies
τ = Kp (p_des − p) + Kd (v_des − v) + τ_ff, clamped to ±144 N m, only after an *enter* frame; *exit* disables,
*zero* re-zeros its position), direct-drive torque/enable/disable frames — step the plant one period with them
and τ_e held, then send: an AK80 reply for every motor commanded in this tick, a direct-drive reply for every
module commanded, every torque-sensor and encoder frame, and the IMU frame (the wearer's q_h) at ``imu_hz``.
Readings carry the calibration offsets of ``configs/hw_calibration.yaml`` (the sensors are "mounted" with the
offsets the calibration measured) and the codecs' quantisation.

Time: :meth:`VirtualExo.advance_to` ticks up to a time (lockstep with a :class:`~.driver.SimClock`: tests);
:meth:`VirtualExo.start` runs ticks in its own thread on the wall clock (the ``--virtual`` CLI run).
Faults: outgoing frames pass through a :class:`~.faults.FaultInjector`; :meth:`silence`, :meth:`spike` and
:meth:`set_error` inject a motor that stops answering, a sensor spike and a motor error code.
"""

from __future__ import annotations

import math
import threading
import time
import uuid

import can
import numpy as np

from . import ak80
from .faults import FaultInjector
from .hwconfig import IMU_FIELDS, JOINTS, HwConfig


class Wearer:
    """q_w(t), q̇_w(t) in exo joints and q_h(t) from a clip (linear interpolation; holds the last sample)."""

    def __init__(self, clip, kinmap=None):
        from atp_warp.sim.exo.kinmap import default_kinmap

        self.clip = clip
        self.km = kinmap or default_kinmap()
        self.fps = float(clip.fps)
        self.T = len(clip.qpos)
        self._qm: dict[int, np.ndarray] = {}

    def _q_m(self, i: int) -> np.ndarray:
        i = min(max(i, 0), self.T - 1)
        if i not in self._qm:
            self._qm[i] = self.km.forward(self.clip.qpos[i])
        return self._qm[i]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_w [5], q̇_w [5], q_h [4]) at time t."""
        x = min(max(t * self.fps, 0.0), self.T - 1.0)
        i = min(int(x), self.T - 2)
        a = x - i
        q0, q1 = self._q_m(i), self._q_m(i + 1)
        qd = (q1 - q0) * self.fps if t * self.fps < self.T - 1 else np.zeros(5)
        q_h = self.clip.qpos[i] * (1 - a) + self.clip.qpos[i + 1] * a
        return q0 * (1 - a) + q1 * a, qd, q_h


class VirtualExo:
    """The virtual device (module docstring). ``channels`` maps each configured bus to a virtual channel."""

    def __init__(self, cfg: HwConfig, channels: dict[str, str] | None = None, params=None, clip=None,
                 injector: FaultInjector | None = None, q0: np.ndarray | None = None):
        from atp_warp.sim.exo.dynamics_warp import ExoBatch
        from atp_warp.sim.exo.model import default_params

        if cfg.calibration is None:
            raise ValueError("the virtual device mounts its sensors with the calibration offsets: none loaded")
        self.cfg = cfg
        self.channels = channels or {b: f"atp-hw-{b}-{uuid.uuid4().hex[:8]}" for b in cfg.buses}
        self.buses = {b: can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
                      for b, ch in self.channels.items()}
        self.params = params or default_params()
        v = cfg.virtual
        if clip is None:
            from atp_warp.tasks.motions import resolve_motions

            clip = resolve_motions(v.get("motion", "synthetic/elbow_flexion"))[0]
        self.wearer = Wearer(clip)
        self.K_c = np.asarray(v.get("cuff_stiffness_nm_rad", [600, 600, 150, 150, 10]), float)
        self.D_c = np.asarray(v.get("cuff_damping_nms_rad", [15, 15, 2.5, 2.5, 0.15]), float)
        self.model_friction = bool(v.get("model_friction", True))
        self.temperature_c = int(v.get("temperature_c", 30))
        self.injector = injector or FaultInjector()
        self.dt = self.params.dt
        self.plant = ExoBatch(self.params, 1, "cpu")
        qw0 = self.wearer.at(0.0)[0] if q0 is None else np.asarray(q0, float)
        self.plant.set_state(qw0, np.zeros(5), qw0[2:], np.zeros(3))
        self._u = self.plant.u.numpy()  # zero-copy views of the plant inputs (CPU arrays)
        self._tau_e = self.plant.tau_e.numpy()
        self._state = tuple(a.numpy() for a in (self.plant.q, self.plant.qd, self.plant.theta, self.plant.theta_d))
        self.t = 0.0
        self.ticks = 0
        self._imu_every = max(1, int(round(1.0 / (cfg.imu_hz * self.dt))))
        cal = cfg.calibration
        self.motor_zero = np.array([cal.motors_zero_rad[m.joint] for m in cfg.motors])
        self.motor_on = np.zeros(3, dtype=bool)
        self.motor_cmd = [ak80.MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)] * 3
        self.motor_tau = np.zeros(3)  # shaft torque applied
        self.motor_error = np.zeros(3, dtype=int)
        self.dd_on = np.zeros(2, dtype=bool)
        self.dd_tau = np.zeros(2)
        self._motor_by_id = {m.can_id: m for m in cfg.motors}
        self._dd_by_id = {}
        for d in cfg.direct_drive:
            for frame in (d.enable, d.disable):
                if frame:
                    self._dd_by_id.setdefault(frame[0], d)
            self._dd_by_id.setdefault(d.command.can_id, d)
        self._silent: dict[str, tuple[float, float]] = {}
        self._errors: dict[str, tuple[float, int]] = {}
        self._spikes: list[tuple[float, str, str, float]] = []
        self.sent = 0
        self.rx = 0
        self._thread: threading.Thread | None = None
        self._run = False
        self.tau_e = np.zeros(5)
        self._update_tau_e()

    # ---- injected device faults ------------------------------------------------------------------------
    def silence(self, joint: str, t_from: float, t_to: float = math.inf) -> None:
        """The AK80 (J3..J5) or direct-drive module (J1, J2) of ``joint`` stops answering in [t_from, t_to)."""
        self._silent[joint] = (t_from, t_to)

    def spike(self, kind: str, joint: str, t: float, delta: float) -> None:
        """Add ``delta`` to one reading (kind: tau_e | encoder | motor | imu (joint = IMU field)) at tick t."""
        self._spikes.append((t, kind, joint, delta))

    def set_error(self, joint: str, t_from: float, code: int) -> None:
        """AK80 of ``joint`` reports error ``code`` from t_from on."""
        self._errors[joint] = (t_from, code)

    def _spiked(self, kind: str, joint: str, x: float) -> float:
        for t, k, j, d in self._spikes:
            if k == kind and j == joint and abs(t - self.t) < 0.5 * self.dt:
                x += d
        return x

    def _is_silent(self, joint: str) -> bool:
        w = self._silent.get(joint)
        return w is not None and w[0] <= self.t < w[1]

    # ---- one tick ----------------------------------------------------------------------------------------
    def _send(self, bus: str, can_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        for m in self.injector.process(bus, msg, self.t):
            self.buses[bus].send(m)
            self.sent += 1

    def _receive(self) -> tuple[set[int], set[int]]:
        """Apply the commands received since the last tick; (motors, modules) that were commanded."""
        motors, modules = set(), set()
        cfg = self.cfg
        for name, bus in self.buses.items():
            while True:
                msg = bus.recv(0.0)
                if msg is None:
                    break
                self.rx += 1
                cid, data = msg.arbitration_id, bytes(msg.data)
                m = self._motor_by_id.get(cid) if name == cfg.ak80_bus else None
                if m is not None:
                    i = m.sea
                    if data == ak80.ENTER:
                        self.motor_on[i] = True
                        motors.add(i)
                    elif data == ak80.EXIT:
                        self.motor_on[i] = False
                        self.motor_cmd[i] = ak80.MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)
                    elif data == ak80.ZERO:
                        self.motor_zero[i] = -float(self._state[2][0][i])
                        motors.add(i)
                    elif self.motor_on[i]:
                        cmd = ak80.unpack_command(data)
                        if cmd is not None:
                            self.motor_cmd[i] = cmd
                            motors.add(i)
                    continue
                d = self._dd_by_id.get(cid)
                if d is None or d.bus != name:
                    continue
                if d.enable and data == d.enable[1]:
                    self.dd_on[d.index] = True
                elif d.disable and data == d.disable[1]:
                    self.dd_on[d.index] = False
                    self.dd_tau[d.index] = 0.0
                else:
                    vals, _ = d.command.decode(data)
                    if vals is not None:
                        self.dd_tau[d.index] = d.sign * vals["torque_nm"] if self.dd_on[d.index] else 0.0
                        modules.add(d.index)
        return motors, modules

    def _motor_shaft(self, i: int) -> tuple[float, float]:
        m = self.cfg.motors[i]
        q, qd, th, thd = self._state
        return m.sign * m.ratio * (th[0][i] + self.motor_zero[i]), m.sign * m.ratio * thd[0][i]

    def _update_tau_e(self) -> None:
        q_w, qd_w, self.q_h = self.wearer.at(self.t)
        q, qd = self._state[0][0].astype(float), self._state[1][0].astype(float)
        self.tau_e = self.K_c * (q_w - q) + self.D_c * (qd_w - qd)

    def tick(self) -> None:
        """One device period (module docstring)."""
        motors, modules = self._receive()
        for i in range(3):  # MIT law at the shaft, then to the joint side of the cable
            m = self.cfg.motors[i]
            if self.motor_on[i]:
                p, v = self._motor_shaft(i)
                c = self.motor_cmd[i]
                tau = c.kp * (c.p_des - p) + c.kd * (c.v_des - v) + c.t_ff
                self.motor_tau[i] = min(max(tau, ak80.T_MIN), ak80.T_MAX)
            else:
                self.motor_tau[i] = 0.0
            self._u[0][2 + i] = m.sign * m.ratio * self.motor_tau[i]
        self._u[0][:2] = self.dd_tau
        self._tau_e[0][:] = self.tau_e
        self.plant.step(model_friction=self.model_friction)
        self.t = (self.ticks + 1) * self.dt
        self.ticks += 1
        self._update_tau_e()
        self._emit(motors, modules)
        for bus, msg in self.injector.due(self.t):
            self.buses[bus].send(msg)
            self.sent += 1

    def _emit(self, motors: set[int], modules: set[int]) -> None:
        cfg, cal = self.cfg, self.cfg.calibration
        q, qd = self._state[0][0].astype(float), self._state[1][0].astype(float)
        for i in sorted(motors):
            m = cfg.motors[i]
            if self._is_silent(m.joint):
                continue
            p, v = self._motor_shaft(i)
            p = self._spiked("motor", m.joint, p)
            err = self._errors.get(m.joint)
            code = err[1] if err is not None and self.t >= err[0] else 0
            self._send(cfg.ak80_bus, cfg.ak80_reply_id,
                       ak80.pack_reply(m.can_id, p, v, self.motor_tau[i], self.temperature_c, code))
        for d in cfg.direct_drive:
            if d.index not in modules or self._is_silent(d.joint):
                continue
            j = d.index
            pos = d.sign * (q[j] + cal.direct_drive_zero_rad[d.joint])
            self._send(d.bus, d.reply.can_id, d.reply.encode(
                {"position_rad": pos, "velocity_rad_s": d.sign * qd[j], "torque_nm": d.sign * self.dd_tau[j],
                 "status": 0}))
        for s in cfg.torque_sensors:
            vals = {f.name: self._spiked("tau_e", f.name, self.tau_e[JOINTS.index(f.name)]
                                         + cal.torque_sensors_zero_nm[f.name]) for f in s.frame.fields}
            self._send(s.bus, s.frame.can_id, s.frame.encode(vals))
        for e in cfg.encoders:
            f = e.frame.field("angle_rad")
            ang = e.sign * (q[e.index] + cal.encoders_zero_rad[e.joint])
            ang = self._spiked("encoder", e.joint, ang)
            while ang < f.lo:
                ang += 2 * math.pi
            while ang >= f.hi:
                ang -= 2 * math.pi
            self._send(e.bus, e.frame.can_id, e.frame.encode({"angle_rad": ang}))
        if cfg.imu is not None and self.ticks % self._imu_every == 0:
            vals = {n: self._spiked("imu", n, float(x)) for n, x in zip(IMU_FIELDS, self.q_h)}
            self._send(cfg.imu.bus, cfg.imu.frame.can_id, cfg.imu.frame.encode(vals))

    def advance_to(self, t: float) -> None:
        """Tick until the device time reaches t (lockstep)."""
        while self.t + 0.5 * self.dt <= t:
            self.tick()

    # ---- own thread (wall clock) ---------------------------------------------------------------------------
    def start(self) -> None:
        """Run ticks on the wall clock in a daemon thread (at most 5 catch-up ticks per wake-up)."""
        self._run = True

        def loop():
            t0 = time.perf_counter()
            while self._run:
                behind = (time.perf_counter() - t0) - self.t
                for _ in range(min(5, int(behind / self.dt))):
                    self.tick()
                if behind > 5 * self.dt:  # fell far behind: drop the backlog, keep real time
                    t0 = time.perf_counter() - self.t
                nxt = t0 + self.t + self.dt
                time.sleep(max(0.0, nxt - time.perf_counter()))

        self._thread = threading.Thread(target=loop, name="atp-virtual-exo", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._run = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        for b in self.buses.values():
            b.shutdown()

    def true_state(self) -> dict[str, np.ndarray]:
        """The plant state (for tests): q, qd, theta, theta_d as float64."""
        return {k: a[0].astype(float) for k, a in zip(("q", "qd", "theta", "theta_d"), self._state)}
