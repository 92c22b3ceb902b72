"""The single-instance ATP stack as the driver runs it: a 1 kHz fast lane and a 200/100 Hz assistance lane.

Fast lane (:class:`FastController`, every cycle, in the loop): M(q), C(q, q̇), g(q) of the exoskeleton by the
Warp kernel on the CPU (one recorded launch, ~10 µs; the numpy twin takes ~2 ms), the friction estimate τ̂_f,
and the passivity controller (:class:`~atp_warp.control.passivity.controller_np.PassivityControllerNP`) tracking
the robot-side desired interaction torque τ_d.

Assistance lane (:class:`AssistPipeline`, on each fresh IMU sample, 200 Hz): the anatomical torque reference
τ_h (:class:`~atp_warp.control.torque_ref.TorqueReference`: MyoArm-24 + the muscle-controller policy, or the
paper's gravity-compensation baseline, or zero), τ_r = J⁻ᵀ(q_h) τ_h (:mod:`atp_warp.sim.exo.kinmap`), and at
the refiner rate (100 Hz) the refinement QP (:class:`~atp_warp.control.refiner.TorqueRefiner`), whose
look-ahead torque becomes τ_d = −τ_d,wearer for the controller. The paper runs this part on a PC and the
interaction controller on a microcontroller; here it runs either inline (deterministic: tests, sim clock) or in
its own process (:class:`ProcessLane`, the real-time default: its ~1 ms per sample would otherwise overrun the
1 kHz cycle). :class:`TauSchedule` ramps the controller's τ_d linearly to each new look-ahead value over one
refiner period (the QP's first-order hold).

Adapters for pieces not in the repository yet (documented in the report): the intention predictor's 70 ms
τ_r sequence is a zero-order hold of the latest τ_r, and the anomaly score is s = 0 with zero sensitivity, so
the QP reduces to rate- and box-limited tracking of τ_r.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from dataclasses import dataclass

import numpy as np

from atp_warp.config import BadInput


# ---------------------------------------------------------------------------------------------------------
class DynamicsEval:
    """M, C, g of one exoskeleton by :func:`atp_warp.sim.exo.dynamics_warp.exo_eval_kernel` on Warp's CPU."""

    def __init__(self, params):
        import warp as wp

        from atp_warp.sim.exo import dynamics_warp as dw

        wp.config.quiet = True
        dev = "cpu"
        self._q = wp.zeros(1, dtype=dw.vec5, device=dev)
        self._qd = wp.zeros(1, dtype=dw.vec5, device=dev)
        self._M = wp.zeros(1, dtype=dw.mat55, device=dev)
        self._C = wp.zeros(1, dtype=dw.mat55, device=dev)
        self._g = wp.zeros(1, dtype=dw.vec5, device=dev)
        self._b = wp.zeros(1, dtype=dw.vec5, device=dev)
        self._pw = dw.params_to_warp(params, dev)
        self._cmd = wp.launch(dw.exo_eval_kernel, dim=1, inputs=[self._pw, self._q, self._qd, self._M, self._C,
                                                                  self._g, self._b], device=dev, record_cmd=True)
        self._qv, self._qdv = self._q.numpy(), self._qd.numpy()  # CPU arrays: zero-copy views
        self._Mv, self._Cv, self._gv = self._M.numpy(), self._C.numpy(), self._g.numpy()

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._qv[0] = q
        self._qdv[0] = qd
        self._cmd.launch()
        return self._Mv[0].astype(float), self._Cv[0].astype(float), self._gv[0].astype(float)


class FastController:
    """Passivity controller + dynamics + friction estimate: ``step(sensor_state, tau_d) -> u [5]``."""

    def __init__(self, params, gains, tanks, dt: float):
        from atp_warp.control.passivity.controller_np import PassivityControllerNP, Sensors

        self.params = params
        self.dyn = DynamicsEval(params)
        self.ctrl = PassivityControllerNP(gains, tanks, dt)
        self._Sensors = Sensors
        self.last = None  # last Command

    def reset(self) -> None:
        """Re-initialise the observers (after a SAFE spell), keeping the tank energies."""
        self.ctrl.reset(H_f0=self.ctrl.H_f, H_o0=self.ctrl.H_o)

    def step(self, st, tau_d: np.ndarray) -> np.ndarray:
        from atp_warp.sim.exo.dynamics import friction_torque

        M, C, g = self.dyn(st.q, st.qd)
        x = self._Sensors(st.q.copy(), st.qd.copy(), st.theta.copy(), st.theta_dot.copy(), st.tau_e.copy(),
                          np.asarray(tau_d, float), M, C, g, friction_torque(self.params, st.qd[2:]))
        self.last = self.ctrl.step(x)
        return self.last.u


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AssistSpec:
    """What produces τ_r (picklable, so a child process can build it): policy | gravity | zero."""

    kind: str = "zero"
    policy_path: str | None = None

    def label(self) -> str:
        return f"policy ({self.policy_path})" if self.kind == "policy" else self.kind


class ZeroAssist:
    """τ_r = 0: the transparent mode (the controller tracks τ_d = 0)."""

    def __call__(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return np.zeros(5)


class GravityAssist:
    """The paper's baseline: MyoArm gravity compensation τ_r = J⁻ᵀ τ_h,grav (:class:`MyoArmGravity`)."""

    def __init__(self):
        from atp_warp.sim.exo.gravity import MyoArmGravity

        self.g = MyoArmGravity()

    def __call__(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return self.g.kinmap.torque_to_exo(q_h, self.g.torque_h(q_h))


class PolicyAssist:
    """τ_r = J⁻ᵀ(q_h) τ_h with τ_h from :class:`TorqueReference` (a TorchScript policy or a built reference)."""

    def __init__(self, policy_or_ref):
        from atp_warp.control.torque_ref import TorqueReference
        from atp_warp.sim.exo.kinmap import default_kinmap

        self.ref = policy_or_ref if isinstance(policy_or_ref, TorqueReference) else TorqueReference(policy_or_ref)
        self.kinmap = default_kinmap()

    def __call__(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return self.kinmap.torque_to_exo(q_h, self.ref.update(q_h, t))


def build_source(spec: AssistSpec):
    if spec.kind == "zero":
        return ZeroAssist()
    if spec.kind == "gravity":
        return GravityAssist()
    if spec.kind == "policy":
        from atp_warp.tasks.policy_io import load_policy

        return PolicyAssist(load_policy(spec.policy_path))
    raise BadInput(f"unknown assist kind {spec.kind!r} (policy | gravity | zero)")


class AssistPipeline:
    """Samples (t, q_h) at the IMU rate → refined robot-side τ_d at the refiner rate (module docstring)."""

    def __init__(self, source, refiner=None):
        from atp_warp.control.refiner import RefinerConfig, TorqueRefiner

        self.source = source
        self.refiner = refiner if refiner is not None else TorqueRefiner(RefinerConfig.load())
        cfg = self.refiner.cfg
        self.dt, self.N = cfg.dt, cfg.horizon
        self.tau_d_wearer = np.zeros(cfg.n_joints)
        self.tau_r = np.zeros(5)
        self.t_next: float | None = None
        self._zero_grad = np.zeros(cfg.n_joints)

    def sample(self, t: float, q_h: np.ndarray) -> tuple[float, np.ndarray] | None:
        """One IMU sample; returns (t, τ_d robot side [5]) when the refiner ran, else None."""
        self.tau_r = np.asarray(self.source(t, np.asarray(q_h, float)), float)
        if self.t_next is None:
            self.t_next = t
        if t + 1e-9 < self.t_next:
            return None
        while self.t_next <= t + 1e-9:
            self.t_next += self.dt
        seq = np.tile(self.tau_r, (self.N, 1))  # intention predictor adapter: zero-order hold
        self.tau_d_wearer = self.refiner.step(seq, 0.0, self._zero_grad, self.tau_d_wearer).copy()
        return t, -self.tau_d_wearer


class TauSchedule:
    """τ_d for the 1 kHz controller: a linear ramp to each new look-ahead value over one refiner period."""

    def __init__(self, period: float):
        self.period = period
        self.start = np.zeros(5)
        self.target = np.zeros(5)
        self.t0 = 0.0

    def value(self, t: float) -> np.ndarray:
        a = min(max((t - self.t0) / self.period, 0.0), 1.0)
        return self.start + a * (self.target - self.start)

    def set(self, t: float, tau: np.ndarray) -> None:
        self.start = self.value(t)
        self.target = np.asarray(tau, float).copy()
        self.t0 = t

    def zero(self) -> None:
        """Drop the assistance (IMU stale, lane lost): τ_d = 0 from now on, no ramp."""
        self.start[:] = 0.0
        self.target[:] = 0.0


# ---------------------------------------------------------------------------------------------------------
class InlineLane:
    """The assistance pipeline called synchronously in the loop (deterministic)."""

    def __init__(self, pipeline: AssistPipeline, label: str = "inline"):
        self.pipeline = pipeline
        self.label = label
        self._out = None
        self.samples = 0
        self.results = 0
        self.error: str | None = None

    def submit(self, t: float, q_h: np.ndarray) -> None:
        self.samples += 1
        out = self.pipeline.sample(t, q_h)
        if out is not None:
            self.results += 1
            self._out = out

    def poll(self):
        out, self._out = self._out, None
        return out

    def close(self) -> None:
        pass


def _lane_main(conn, spec: AssistSpec) -> None:
    """Child process of :class:`ProcessLane`: build the pipeline, then answer samples (newest first)."""
    try:
        from atp_warp.control.torque_ref import single_thread_blas

        single_thread_blas()
        pipe = AssistPipeline(build_source(spec))
    except BaseException as e:  # noqa: BLE001 - reported to the parent as one line
        conn.send(("error", f"{type(e).__name__}: {e}".splitlines()[0]))
        return
    conn.send(("ready", spec.label()))
    try:
        while True:
            msg = conn.recv()
            while msg[0] == "sample" and conn.poll():  # fell behind: skip to the newest sample
                msg = conn.recv()
            if msg[0] != "sample":
                break
            out = pipe.sample(msg[1], msg[2])
            if out is not None:
                conn.send(("tau", out[0], out[1]))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    except BaseException:  # noqa: BLE001
        try:
            conn.send(("error", traceback.format_exc().strip().splitlines()[-1]))
        except OSError:
            pass


class ProcessLane:
    """The assistance pipeline in a child process (spawn), fed through a pipe; never blocks the loop."""

    def __init__(self, spec: AssistSpec, ready_timeout_s: float = 120.0):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_lane_main, args=(child, spec), daemon=True, name="atp-assist-lane")
        self.proc.start()
        child.close()
        self.label = f"process: {spec.label()}"
        self.samples = 0
        self.results = 0
        self.error: str | None = None
        if not self._conn.poll(ready_timeout_s):
            self.close()
            raise RuntimeError(f"assist lane did not start within {ready_timeout_s} s")
        msg = self._conn.recv()
        if msg[0] != "ready":
            self.close()
            raise BadInput(f"assist lane: {msg[1]}")

    def submit(self, t: float, q_h: np.ndarray) -> None:
        if self.error is None:
            try:
                self._conn.send(("sample", t, np.asarray(q_h, float)))
                self.samples += 1
            except (OSError, ValueError) as e:
                self.error = f"lane pipe: {e}"

    def poll(self):
        out = None
        try:
            while self.error is None and self._conn.poll():
                msg = self._conn.recv()
                if msg[0] == "tau":
                    out = (msg[1], msg[2])
                    self.results += 1
                else:
                    self.error = str(msg[1])
        except (EOFError, OSError) as e:
            self.error = f"lane died: {e or 'EOF'}"
        return out

    def close(self) -> None:
        try:
            self._conn.send(("stop",))
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=2.0)
        self._conn.close()
