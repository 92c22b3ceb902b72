"""The single-instance ATP stack as the driver runs it: a 1 kHz fast lane and a 200/100 Hz assistance lane.

Fast lane (:class:`FastController`, every cycle, in the loop): M(q), C(q, q̇), g(q) of the exoskeleton by the
Warp kernel on the CPU (one recorded launch, ~7 µs; the numpy twin takes ~2 ms), the friction estimate τ̂_f,
and the passivity controller (:class:`~atp_warp.control.passivity.controller_np.PassivityControllerNP`) tracking
the robot-side desired interaction torque τ_d. With the CAN codecs and the safety layer this is all that the
1 kHz cycle computes (``docs/hw.md``).

Assistance lane (:class:`AssistCore`, on each fresh IMU sample, 200 Hz): the one implementation of the rest of
the stack, :class:`~atp_warp.control.pipeline.ATPPipeline` — τ_h from MyoArm-24 + the muscle-controller policy
(:class:`~atp_warp.control.torque_ref.TorqueReference`) at the wearer pose the IMUs measure, τ_r = J⁻ᵀ(q_h) τ_h,
and at the refiner rate (100 Hz) the intention predictor's τ_r sequence, the anomaly score s with ∂s/∂τ_e and
the refinement QP (:class:`~atp_warp.control.refiner.SafeRefiner`), whose look-ahead torque becomes
τ_d = −τ_d,wearer for the controller. A refiner step costs ~5 ms on the 2-core dev box (mostly the kinematic
map at the predicted poses and the anomaly score's gradient), so on the wall clock the lane runs in its own
process (:class:`ProcessLane`: the other core, niced below the loop, fed the newest sample through a pipe;
the loop never waits for it). :class:`InlineLane` calls the same core synchronously (deterministic: tests,
``--sim-clock``). A thread would share the GIL with the loop: its mostly-Python work would stall the cycle.
:class:`TauSchedule` ramps the controller's τ_d linearly to each new look-ahead value over one refiner period
(the QP's first-order hold).

What the pipeline is built from (:class:`StackSpec`, picklable, so the lane's process builds the same one):
the τ_h source (:class:`AssistSpec`: policy | gravity | zero) and ``models``:

* ``trained`` (default) — the shipped intention predictor ``assets/intention/intention.pt`` and anomaly score
  ``assets/anomaly/anomaly.pt``; a missing file is a start-up error (exit 2), never a silent fallback;
* ``standin`` — only when selected explicitly (``--models standin``, ``assist.models`` in ``configs/hw.yaml``):
  the constant-velocity predictor and s = 0 (:class:`~atp_warp.control.pipeline.ConstantVelocityPredictor`,
  :class:`~atp_warp.control.pipeline.ZeroScorer`), no torch models: tests of the hardware layer, machines
  without the assets.

Samples travel as one float64 vector (:func:`pack_sample`, layout :data:`SAMPLE_SLICES`): the loop time and the
calibrated sensor state q, q̇, θ, θ̇, τ_e and the IMU pose q_h.
"""

from __future__ import annotations

import collections
import math
import multiprocessing as mp
import os
import time
import traceback
from dataclasses import dataclass

import numpy as np

from atp_warp.config import ASSETS, BadInput, policy_label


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
        self._b = wp.zeros(0, dtype=dw.vec5, device=dev)  # empty: no C q̇ + g (the controller takes C and g)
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
        from atp_warp.control.passivity.controller_np import (
            PassivityControllerNP,
            Sensors,
        )
        from atp_warp.sim.exo.dynamics import friction_torque

        self.params = params
        self.dyn = DynamicsEval(params)
        self.ctrl = PassivityControllerNP(gains, tanks, dt)
        self._Sensors = Sensors
        self._friction = friction_torque
        self.last = None  # last Command

    def reset(self) -> None:
        """Re-initialise the observers (after a SAFE spell), keeping the tank energies."""
        self.ctrl.reset(H_f0=self.ctrl.H_f, H_o0=self.ctrl.H_o)

    def step(self, st, tau_d: np.ndarray) -> np.ndarray:
        M, C, g = self.dyn(st.q, st.qd)
        x = self._Sensors(st.q.copy(), st.qd.copy(), st.theta.copy(), st.theta_dot.copy(), st.tau_e.copy(),
                          np.asarray(tau_d, float), M, C, g, self._friction(self.params, st.qd[2:]))
        self.last = self.ctrl.step(x)
        return self.last.u


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AssistSpec:
    """What produces τ_h (picklable, so a child process can build it): policy | gravity | zero."""

    kind: str = "zero"
    policy_path: str | None = None
    qd_window_s: float | None = None  # policy: TorqueReference's q̇_h window (None: configs/pipeline.yaml)

    def label(self) -> str:
        return f"policy ({policy_label(self.policy_path)})" if self.kind == "policy" else self.kind


class ZeroAssist:
    """τ_h = 0: the transparent mode (the controller tracks τ_d = 0)."""

    def tau_h(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return np.zeros(4)

    def __call__(self, t: float, q_h: np.ndarray) -> np.ndarray:
        """τ_r [5] (= 0)."""
        return np.zeros(5)


class GravityAssist:
    """The paper's baseline: MyoArm gravity compensation τ_h,grav(q_h) (:class:`MyoArmGravity`); stateless, so
    :class:`~atp_warp.control.pipeline.ATPPipeline` evaluates it at the predicted poses too."""

    stateless = True  # τ_h depends on q_h alone: the pipeline may evaluate it at predicted poses

    def __init__(self):
        from atp_warp.sim.exo.gravity import MyoArmGravity

        self.g = MyoArmGravity()

    def tau_h(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return self.g.torque_h(q_h)

    def __call__(self, t: float, q_h: np.ndarray) -> np.ndarray:
        """τ_r = J⁻ᵀ τ_h,grav [5]."""
        return self.g.kinmap.torque_to_exo(q_h, self.g.torque_h(q_h))


class PolicyAssist:
    """τ_h from :class:`TorqueReference` (MyoArm-24 + a TorchScript policy, or a built reference)."""

    def __init__(self, policy_or_ref, qd_window: float | None = None):
        """``qd_window``: the q̇_h window of a TorqueReference built here (None: configs/pipeline.yaml); a built
        reference keeps its own, so passing both is refused."""
        from atp_warp.control.torque_ref import TorqueReference

        if isinstance(policy_or_ref, TorqueReference) and qd_window is not None:
            raise ValueError("PolicyAssist: a built TorqueReference has its own qd_window; pass one or the other")
        self.ref = (policy_or_ref if isinstance(policy_or_ref, TorqueReference)
                    else TorqueReference(policy_or_ref, qd_window=qd_window))
        if self.ref.policy is None:  # TorqueReference(None) observes only: never a torque source for a motor
            raise ValueError("PolicyAssist needs a policy (or a TorqueReference with one), not None")
        self._km = None

    def tau_h(self, t: float, q_h: np.ndarray) -> np.ndarray:
        return self.ref.update(q_h, t)

    def __call__(self, t: float, q_h: np.ndarray) -> np.ndarray:
        """τ_r = J⁻ᵀ(q_h) τ_h [5]."""
        if self._km is None:
            from atp_warp.sim.exo.kinmap import default_kinmap

            self._km = default_kinmap()
        return self._km.torque_to_exo(q_h, self.ref.update(q_h, t))


def build_source(spec: AssistSpec):
    if spec.kind == "zero":
        return ZeroAssist()
    if spec.kind == "gravity":
        return GravityAssist()
    if spec.kind == "policy":
        from atp_warp.tasks.policy_io import load_policy

        return PolicyAssist(load_policy(spec.policy_path), qd_window=spec.qd_window_s)
    raise BadInput(f"unknown assist kind {spec.kind!r} (policy | gravity | zero)")


MODELS = ("trained", "standin")
TRAINED_MODELS = {"anomaly score": ("anomaly", "anomaly.pt"), "intention predictor": ("intention", "intention.pt")}


@dataclass(frozen=True)
class StackSpec:
    """The whole assistance stack (module docstring); picklable."""

    assist: AssistSpec = AssistSpec()
    models: str = "trained"  # trained | standin (explicit only)
    guidance: bool = True  # anomaly-score guidance of the refiner (False: the paper's ablation)
    predict_points: int = 3  # configs/pipeline.yaml predict_points
    imu_pose: bool = True  # q_h from the IMU sample; False: f⁻¹(q_m) of the encoders

    def label(self) -> str:
        return f"{self.assist.label()}, models {self.models}" + ("" if self.guidance else ", no guidance")


def require_models(spec: StackSpec) -> dict:
    """The model files ``spec`` needs ({} for the stand-ins); BadInput (one line) when one is missing."""
    if spec.models not in MODELS:
        raise BadInput(f"assist models must be one of {MODELS}, got {spec.models!r}")
    if spec.models == "standin":
        return {}
    paths = {k: ASSETS / d / f for k, (d, f) in TRAINED_MODELS.items()}
    for what, p in paths.items():
        if not p.is_file():
            raise BadInput(f"{p}: trained {what} not found (python -m atp_warp.control.anomaly.train --out "
                           f"assets), or select the stand-ins explicitly with --models standin")
    return paths


def build_pipeline(spec: StackSpec, source=None, keep_records: bool = True, scorer=None, predictor=None):
    """The :class:`~atp_warp.control.pipeline.ATPPipeline` of ``spec`` — the one builder of the pipeline, for the
    hardware stack and the simulations (:func:`atp_warp.control.scenarios.build_pipeline`). ``source``,
    ``scorer``, ``predictor`` override what ``spec`` names; the trained models must exist (one-line BadInput)."""
    from atp_warp.control import pipeline as P
    from atp_warp.control.refiner import RefinerConfig, SafeRefiner

    refiner = SafeRefiner(RefinerConfig.load(grad_sign=-1.0))
    horizon_s = refiner.cfg.dt * np.arange(1, refiner.cfg.horizon + 1)
    if scorer is None or predictor is None:
        paths = require_models(spec)
        trained = spec.models == "trained"
        if scorer is None:
            scorer = P.default_scorer(paths["anomaly score"]) if trained else P.ZeroScorer()
        if predictor is None:
            predictor = (P.default_predictor(horizon_s, paths["intention predictor"]) if trained
                         else P.ConstantVelocityPredictor(horizon_s))
    src = source if source is not None else build_source(spec.assist)
    return P.ATPPipeline(src, refiner=refiner, scorer=scorer, predictor=predictor, guidance=spec.guidance,
                         predict_points=spec.predict_points, keep_records=keep_records)


# ---------------------------------------------------------------------------------------------------------
SAMPLE_SLICES = {"t": slice(0, 1), "q": slice(1, 6), "qd": slice(6, 11), "theta": slice(11, 14),
                 "theta_dot": slice(14, 17), "tau_e": slice(17, 22), "q_h": slice(22, 26)}
SAMPLE_LEN = 26


def pack_sample(t: float, st, out: np.ndarray | None = None) -> np.ndarray:
    """One assistance-lane sample [26] from the loop time and a :class:`~.interface.SensorState`."""
    x = np.empty(SAMPLE_LEN) if out is None else out
    x[SAMPLE_SLICES["t"]] = t
    for name in ("q", "qd", "theta", "theta_dot", "tau_e", "q_h"):
        x[SAMPLE_SLICES[name]] = getattr(st, name)
    return x


class AssistCore:
    """Samples → robot-side τ_d through one :class:`~atp_warp.control.pipeline.ATPPipeline` (module docstring)."""

    def __init__(self, pipeline, imu_pose: bool = True):
        self.pipeline = pipeline
        self.imu_pose = bool(imu_pose)

    def sample(self, x: np.ndarray) -> np.ndarray | None:
        """One sample [26]; the robot-side τ_d [5] when the refiner ran on it, else None."""
        p = self.pipeline
        n0 = p.refined
        f = {name: x[sl] for name, sl in SAMPLE_SLICES.items()}
        out = p.step(float(f["t"][0]), f["q"], f["qd"], f["theta"], f["theta_dot"], f["tau_e"],
                     q_h=f["q_h"] if self.imu_pose else None)
        return np.array(out, float) if p.refined != n0 else None

    def warmup(self, n: int = 3) -> None:
        """Run the predictor and the scorer ``n`` times on a zero window (TorchScript's profiling executor
        optimises on the first calls: ~0.2 s each), leaving the pipeline's state untouched."""
        p = self.pipeline
        for _ in range(n):
            z = np.zeros((int(p.predictor.window), 5))
            p.predictor.predict(z, z)
            p.scorer.score_and_grad(np.zeros((int(p.scorer.window), 21)))


def build_core(spec: StackSpec, keep_records: bool = False) -> AssistCore:
    return AssistCore(build_pipeline(spec, keep_records=keep_records), spec.imu_pose)


# ---------------------------------------------------------------------------------------------------------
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
class _Times(collections.deque):
    """The last ``maxlen`` durations (s) and the largest one seen since the start."""

    def __init__(self, maxlen: int):
        super().__init__(maxlen=maxlen)
        self.max = -math.inf

    def append(self, x: float) -> None:
        super().append(x)
        self.max = max(self.max, x)


class LaneStats:
    """What a lane reports: samples in, processed, dropped (the worker skipped to a newer one), refined
    results, the worker's compute time per processed sample and the result latency (sample → in the loop).

    Times are kept for the last :data:`WINDOW` samples only (median and p99 over those; max over the whole
    run), so that a lane running for hours holds a bounded amount of memory."""

    WINDOW = 1 << 16

    def __init__(self):
        self.samples = 0
        self.processed = 0
        self.dropped = 0
        self.results = 0
        self.work = _Times(self.WINDOW)
        self.latency = _Times(self.WINDOW)

    @staticmethod
    def _ms(x: _Times) -> dict:
        if not len(x):
            return {}
        a = 1e3 * np.asarray(x)
        return {"median": round(float(np.median(a)), 4), "p99": round(float(np.percentile(a, 99)), 4),
                "max": round(1e3 * x.max, 4)}

    def summary(self) -> dict:
        return {"samples": self.samples, "processed": self.processed, "dropped": self.dropped,
                "refined": self.results, "work_ms": self._ms(self.work), "latency_ms": self._ms(self.latency)}


class _Lane:
    """What both lanes share: a label, counters, the first error and (``log``) every (t, τ) result."""

    def __init__(self, label: str, log: bool):
        self.label = label
        self.stats = LaneStats()
        self.error: str | None = None
        self.log: list[tuple[float, np.ndarray]] | None = [] if log else None

    @property
    def samples(self) -> int:
        return self.stats.samples

    @property
    def results(self) -> int:
        return self.stats.results


class InlineLane(_Lane):
    """The assistance core called synchronously in the loop (deterministic). ``log``: keep every result."""

    def __init__(self, core: AssistCore, label: str = "inline", log: bool = False):
        super().__init__(label, log)
        self.core = core
        self._out = None

    def submit(self, x: np.ndarray) -> None:
        st = self.stats
        st.samples += 1
        t0 = time.perf_counter()
        tau = self.core.sample(x)
        st.work.append(time.perf_counter() - t0)
        st.processed += 1
        if tau is not None:
            st.results += 1
            self._out = (float(x[0]), tau)
            if self.log is not None:
                self.log.append(self._out)

    def poll(self, now: float | None = None):
        out, self._out = self._out, None
        if out is not None and now is not None:
            self.stats.latency.append(now - out[0])  # 0: computed in this very cycle
        return out

    def close(self) -> None:
        pass


_RESULT_LEN = 11  # consumed, t, refined, τ_d [5], s, work_s, dropped


def _lane_main(conn, spec: StackSpec, nice: int, cpu: int | None) -> None:
    """Child process of :class:`ProcessLane`: build the core, then answer samples (newest first)."""
    try:
        if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # a real-time loop: the lane is not
        cur = os.nice(0)
        if nice > cur:
            os.nice(int(nice) - cur)  # at least as nice as the loop (raising priority would need privileges)
        if cpu is not None:
            os.sched_setaffinity(0, {int(cpu)})
        import torch

        from atp_warp.control.torque_ref import single_thread_blas

        torch.set_num_threads(1)
        single_thread_blas()
        core = build_core(spec)
        core.warmup()
    except BaseException as e:  # noqa: BLE001 - reported to the parent as one line
        conn.send(("error", f"{type(e).__name__}: {e}".splitlines()[0]))
        return
    conn.send(("ready", spec.label()))
    consumed = dropped = 0
    res = np.zeros(_RESULT_LEN)
    try:
        while True:
            msg = conn.recv_bytes()
            consumed += 1
            while msg and conn.poll():  # fell behind: skip to the newest sample
                msg = conn.recv_bytes()
                consumed += 1
                dropped += 1
            if not msg:
                break
            x = np.frombuffer(msg, dtype=np.float64)
            t0 = time.perf_counter()
            tau = core.sample(x)
            res[:] = 0.0
            res[0], res[1], res[9], res[10] = consumed, x[0], time.perf_counter() - t0, dropped
            if tau is not None:
                res[2], res[3:8], res[8] = 1.0, tau, core.pipeline.s
            conn.send_bytes(b"R" + res.tobytes())
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    except BaseException:  # noqa: BLE001
        try:
            conn.send_bytes(b"E" + traceback.format_exc().strip().splitlines()[-1].encode())
        except OSError:
            pass


class ProcessLane(_Lane):
    """The assistance core in a child process (spawn), fed through a pipe; never blocks the loop.

    nice: the child's niceness (absolute, at least the loop's: a loop started with ``nice -n -10`` or ``chrt``
    wins the CPU over its lane, while the lane keeps normal priority against everything else; a real-time
    scheduling policy is not inherited); cpu: pin the child to that core (None: the scheduler's choice).
    ``log``: keep every refined result (tests)."""

    def __init__(self, spec: StackSpec, ready_timeout_s: float = 180.0, nice: int = 0, cpu: int | None = None,
                 log: bool = False):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_lane_main, args=(child, spec, nice, cpu), daemon=True,
                                name="atp-assist-lane")
        self.proc.start()
        child.close()
        super().__init__(f"process: {spec.label()}", log)
        self._consumed = 0
        if not self._conn.poll(ready_timeout_s):
            self.close()
            raise RuntimeError(f"assist lane did not start within {ready_timeout_s} s")
        try:
            msg = self._conn.recv()
        except (EOFError, OSError):
            self.close()
            raise RuntimeError(f"assist lane exited before it was ready (exit code {self.proc.exitcode})") from None
        if msg[0] != "ready":
            self.close()
            raise BadInput(f"assist lane: {msg[1]}")

    def submit(self, x: np.ndarray) -> None:
        if self.error is None:
            try:
                self._conn.send_bytes(np.asarray(x, np.float64).tobytes())
                self.stats.samples += 1
            except (OSError, ValueError) as e:
                self.error = f"lane pipe: {e}"

    def _take(self, now: float | None):
        msg = self._conn.recv_bytes()
        if msg[:1] != b"R":
            self.error = msg[1:].decode(errors="replace") or "lane error"
            return None
        r = np.frombuffer(msg[1:], dtype=np.float64)
        st = self.stats
        self._consumed = int(r[0])
        st.processed += 1
        st.dropped = int(r[10])
        st.work.append(float(r[9]))
        if r[2] == 0.0:
            return None
        st.results += 1
        if now is not None:
            st.latency.append(now - float(r[1]))
        out = (float(r[1]), r[3:8].copy())
        if self.log is not None:
            self.log.append(out)
        return out

    def poll(self, now: float | None = None):
        """The newest refined (t, τ_d) that arrived since the last poll, or None (never blocks)."""
        out = None
        try:
            while self.error is None and self._conn.poll():
                r = self._take(now)
                if r is not None:
                    out = r
        except (EOFError, OSError) as e:
            self.error = f"lane died: {e or 'EOF'}"
        return out

    def sync(self, timeout_s: float = 60.0) -> None:
        """Wait until the worker has consumed every submitted sample (tests: one sample at a time)."""
        end = time.perf_counter() + timeout_s
        while self.error is None and self._consumed < self.stats.samples:
            if not self._conn.poll(max(0.0, end - time.perf_counter())):
                raise TimeoutError(f"assist lane: {self.stats.samples - self._consumed} samples unanswered")
            self._take(None)

    def close(self) -> None:
        try:
            self._conn.send_bytes(b"")
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=2.0)
        self._conn.close()
