"""Single-instance (numpy, float64) passivity-based interaction controller: the hardware path (1 kHz, one core).

Implements the paper's "Interactive control" on the 5-joint layout (J1, J2 direct drive; J3..J5 cable SEAs)
for one exoskeleton. The batched twin is :class:`.controller_warp.PassivityController` (same inputs, same
order of operations; tests compare them). One step, every quantity at the current sample k:

 1. τ̃ = τ_d − τ_e; τ̃̇ by a dirty derivative (cutoff ``tau_dot_cutoff_hz``; 0 = backward difference);
    F_f = K_p τ̃ + K_d τ̃̇ + τ_e.
 2. Torque tank (P_f = q̇ᵀF_f) → λ_f* = γ_f + α_f(1 − γ_f); F̄_f = λ_f F_f (equ:F_cor), λ_f = λ_f* (``tau_s`` ≤ dt)
    or a lagged state starting at 1; the tanks are charged for the applied scale (tanks.py).
 3. Joint observer output q̂̇ = η_q + β_q q̃, q̃ = q − q̂ (equ:joint_ob); observer tank (P_o = q̂̇ᵀ(F̄_f − τ_e))
    → λ_o, the applied state (lag towards λ_o*, reserve cap H_o/L_o, tanks.py); q̂̇̄ = λ_o q̂̇ (equ:q_cor);
    q̃̇̄ = q̇ − q̂̇̄.
 4. η̇_q = M⁻¹[S₁u + S₂ᵀK(θ − S₂q) + τ_e + S₂ᵀτ̂_f − Cη_q − g + K_q q̃] (equ:joint_ob; S₁u = the last applied
    command); q̂̈̄ = λ_o(η̇_q + β_q(q̇ − q̂̇)) + λ̇_o q̂̇ is the derivative of the corrected rate q̂̇̄, with
    λ̇_o = (λ_o,k+1 − λ_o,k)/dt known at this sample: the joint-side closed loop equ:dynamic2 holds for q̃̇̄ and
    the term −λ̇_o q̂̇ᵀMq̃̇̄ of Ḣ̄, which equ:Hdot_final leaves out, is cancelled (docs/passivity.md, item 3).
 5. r = M q̂̈̄ + C q̂̇̄ + g − K_v q̃̇̄ − F̄_f; S₁u = S₁ r (equ:u_direct);
    θ_d = S₂q + K⁻¹[−k_g sgn(S₂q̃̇̄) − τ̂_f + S₂ r] (equ:desire_th).
 6. Desired-input observer (equ:joint_des_ob) e = θ_d,f − θ̂_d, θ̂̇_d = η_e + β_e e, η̇_e = θ̈_d,f + B⁻¹K_e e,
    run on θ_d,f: θ_d through a critically damped 2nd-order filter (``theta_d_filter_hz``), whose rate and
    acceleration are exact states — so ė = θ̇_d,f − θ̂̇_d needs no differentiation. The filter and the observer
    start at θ_d,f = θ̂_d = θ_d, θ̇_d,f = η_e = θ̇ (e = 0; a start away from θ_d is a motor-loop step).
 7. Sliding law (equ:u_sea): Δθ̂ = θ − θ̂_d, s = Δθ̂̇ + α_θΔθ̂, θ̈_r = η̇_e + β_e ė − α_θΔθ̂̇ (the exact
    derivative of θ̇_r = θ̂̇_d − α_θΔθ̂), S₂u = K(θ − S₂q) + Bθ̈_r − K_s s − K_θΔθ̂: equ:closed-loop2 holds.
 8. Storage H̄ (equ:wholeH) of this sample, then explicit-Euler updates of q̂, η_q, θ̂_d, η_e, θ_d,f, H_f, H_o.

Deviations from the paper's text, each forced by a degenerate loop in it (docs/passivity.md derives them):
* equ:joint_des_ob's model term B⁻¹[S₂u − K(θ − S₂q)] is the motor acceleration produced by the very S₂u that
  equ:u_sea computes from the observer's rate: substituting gives S₂u = S₂u + (terms without u), so u is
  undetermined (with a one-sample delay it becomes an integrator u_k = u_{k−1} + …, which diverges for the
  paper's gains), and the observer with the true motor acceleration makes Δθ̂, s independent of u. The model
  term here is θ̈_d,f, the acceleration of the prefiltered command, and ė uses θ̇_d,f; then equ:closed-loop2
  holds exactly and Bż = −K_e e is replaced by Bż = −(Bα_θ + K_s)Δθ̂̇ − (α_θK_s + K_θ)Δθ̂ (e = 0): the
  motor part of H̄ stays dissipative when the matrix of :func:`.conditions.p_realized` is positive definite
  (checked with equ:con1–3). The only non-dissipative coupling left is q̃̇ᵀS₂ᵀK(θ_d − θ̂_d) (filter lag × joint
  observer error), which the passivity tests bound numerically.
* equ:joint_ob with equ:u_direct has the same loop on the direct-drive rows (q̂̈ contains S₁u); there the
  observer uses the last applied S₁u (one sample, 1 ms), which turns equ:u_direct into a PI torque loop.
* The observer state q̂ integrates the raw q̂̇ (the correction q̂̇̄ = λ_o q̂̇ acts on what the control law
  uses): integrating q̂̇̄ lets q̃ grow without bound while λ_o ≈ 0 and the first sample after the tank refills
  then commands a huge q̂̇̄.
* The binary γ may be smoothed on the passive side only (``eps_w``), and the applied λ_o lags λ_o* (``tau_s``)
  under the reserve cap, its rate compensated, with the tanks charged for the applied λ (tanks.py): tab:passiv's
  R ≤ 0 holds for any applied λ. The paper's instantaneous λ_o* (τ_o ≤ dt) is kept for comparison; the start-up
  check (conditions.require_tanks) rejects it.

Bad input: any non-finite value among the sensor inputs (or a non-finite result, e.g. a singular M) gives the
safe command u = 0 (safe torque off: the actuators inject no energy; the exoskeleton is backdrivable), sets
``flags`` (1 = non-finite input, 2 = non-finite result), leaves the controller state untouched and
re-initialises the observers from the next good sample (the tanks keep their energy). No NaN leaves ``step``.
A finite command beyond ``gains.u_abort_nm`` on any joint (flags 4) is treated the same way: it only comes from
a diverging closed loop (docs/passivity.md, "Divergence"), and passing it on lets the plant overflow to NaN.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .gains import CABLE, DIRECT, NJ, Gains, TankParams
from .tanks import (
    lam_rate,
    observer_rate,
    observer_scale_next,
    torque_scale,
    observer_tank,
    reserve_cap,
    torque_rate,
    torque_tank,
)

FLAG_BAD_INPUT = 1
FLAG_BAD_RESULT = 2
FLAG_DIVERGED = 4


@dataclasses.dataclass
class Sensors:
    """One sample of the controller's inputs (joint-indexed J1..J5, SEA-indexed J3..J5)."""

    q: np.ndarray  # [5] joint angles [rad]
    qd: np.ndarray  # [5] joint rates [rad/s]
    theta: np.ndarray  # [3] SEA motor angles θ (joint side of the reduction) [rad]
    theta_dot: np.ndarray  # [3] motor rates θ̇ [rad/s]
    tau_e: np.ndarray  # [5] measured interaction torque on the robot τ_e [Nm]
    tau_d: np.ndarray  # [5] desired interaction torque τ_d [Nm]
    M: np.ndarray  # [5,5] inertia matrix M(q)
    C: np.ndarray  # [5,5] Coriolis matrix C(q̇, q)
    g: np.ndarray  # [5] gravity vector g(q)
    tau_f_hat: np.ndarray  # [3] friction estimate τ̂_f of the SEA joints (offline polynomial fit) [Nm]


@dataclasses.dataclass
class Command:
    """Controller outputs of one sample (all finite)."""

    u: np.ndarray  # [5] S₁u joint torques (J1, J2) and S₂u motor torques (J3..J5) [Nm]
    theta_d: np.ndarray  # [3] motor-side desired position θ_d (equ:desire_th) [rad]
    F_f_bar: np.ndarray  # [5] corrected torque term F̄_f (equ:F_cor) [Nm]
    q_hat_dot_bar: np.ndarray  # [5] corrected observer rate q̂̇̄ (equ:q_cor) [rad/s]
    tank: np.ndarray  # [12] H_f, H_o, γ_f, α_f, β_f, λ_f, γ_o, α_o, β_o, λ_o, P_f, P_o (see TANK_FIELDS)
    storage: np.ndarray  # [5] H̄ parts: ½q̃̇̄ᵀMq̃̇̄, ½zᵀBz, ½sᵀBs, ½Δθ̂ᵀ(2α_θK_s+K_θ)Δθ̂, H̄ total (with tanks)
    flags: int  # 0 ok; 1 non-finite input; 2 non-finite result; 4 |u| > u_abort_nm (safe command u = 0)


TANK_FIELDS = ("H_f", "H_o", "gamma_f", "alpha_f", "beta_f", "lam_f", "gamma_o", "alpha_o", "beta_o", "lam_o",
               "P_f", "P_o")
STORAGE_FIELDS = ("kin", "z", "s", "pos", "H_bar")


def smooth_sign(x: np.ndarray, eps: float) -> np.ndarray:
    """sgn(x), or tanh(x/ε) for ε > 0 (the documented smooth option of the k_g term)."""
    return np.sign(x) if eps <= 0 else np.tanh(x / eps)


def derivative_gain(cutoff_hz: float, dt: float) -> float:
    """ω of the dirty derivative ẏ = ω(x − w), ẇ = ẏ: 2π f_c capped at 1/dt (1/dt = backward difference)."""
    return 1.0 / dt if cutoff_hz <= 0 else min(2.0 * np.pi * cutoff_hz, 1.0 / dt)


class PassivityControllerNP:
    """One exoskeleton's passivity-based controller (float64). See the module docstring for the algorithm.

    ``tanks.enabled = False`` is the ablation without tanks (F̄_f = F_f, q̂̇̄ = q̂̇, tank energies frozen).
    """

    def __init__(self, gains: Gains, tanks: TankParams, dt: float):
        self.g, self.tanks, self.dt = gains, tanks, float(dt)
        self.reset()

    def reset(self, H_f0: float | None = None, H_o0: float | None = None) -> None:
        """Forget the observers (re-initialised at the next sample) and set the tanks (default: their H0)."""
        self.H_f = self.tanks.torque.H0 if H_f0 is None else float(H_f0)
        self.H_o = self.tanks.observer.H0 if H_o0 is None else float(H_o0)
        self.initialized = False
        self.q_hat = np.zeros(NJ)  # q̂, joint observer position (equ:joint_ob)
        self.eta_q = np.zeros(NJ)  # η_q, joint observer auxiliary variable
        self.w_tau = np.zeros(NJ)  # state of the dirty derivative of τ̃
        self.theta_hat_d = np.zeros(3)  # θ̂_d, estimated desired input (equ:joint_des_ob)
        self.eta_e = np.zeros(3)  # η_e, its auxiliary variable
        self.theta_d_f = np.zeros(3)  # θ_d,f, prefiltered θ_d
        self.theta_d_f_dot = np.zeros(3)  # θ̇_d,f
        self.lam_f = 1.0  # applied λ_f (follows λ_f*, tanks.py)
        self.lam_o = 1.0  # applied λ_o
        self.nu_o = 0.0  # its rate, a state when the observer lag is of order 2 (tanks.observer_scale_next)
        self.u_prev = np.zeros(NJ)  # the last applied command (S₁u in the joint observer)

    def _safe(self, flag: int) -> Command:
        self.initialized = False  # observers restart from the next good sample; tanks keep their energy
        self.u_prev = np.zeros(NJ)
        z5 = np.zeros(NJ)
        tank = np.zeros(len(TANK_FIELDS))
        tank[0], tank[1] = self.H_f, self.H_o
        storage = np.zeros(len(STORAGE_FIELDS))
        return Command(z5, np.zeros(3), z5.copy(), z5.copy(), tank, storage, flag)

    def step(self, x: Sensors, dt: float | None = None) -> Command:
        """One control sample (module docstring, steps 1–8)."""
        dt = self.dt if dt is None else float(dt)
        total = 0.0  # one sum: NaN and ±Inf propagate (so does an overflow of absurd values: also rejected)
        for f in (x.q, x.qd, x.theta, x.theta_dot, x.tau_e, x.tau_d, x.M, x.C, x.g, x.tau_f_hat):
            total += np.sum(f)
        if not np.isfinite(total):
            return self._safe(FLAG_BAD_INPUT)
        try:
            cmd, new = self._compute(x, dt)
        except np.linalg.LinAlgError:
            return self._safe(FLAG_BAD_RESULT)
        if not np.isfinite(np.sum(cmd.u) + np.sum(cmd.storage) + sum(np.sum(v) for v in new.values())):
            return self._safe(FLAG_BAD_RESULT)
        if np.any(np.abs(cmd.u) > self.g.u_abort_nm):
            return self._safe(FLAG_DIVERGED)
        for k, v in new.items():
            setattr(self, k, v)
        self.initialized = True
        return cmd

    def _compute(self, x: Sensors, dt: float) -> tuple[Command, dict]:
        g, tk = self.g, self.tanks
        a = g.active
        s1, c = (DIRECT * a)[:2], (CABLE * a)[2:]  # active direct-drive joints, active SEAs
        q, qd, th, thd = (np.asarray(v, float) for v in (x.q, x.qd, x.theta, x.theta_dot))
        tau_e, M, C, grav = (np.asarray(v, float) for v in (x.tau_e, x.M, x.C, x.g))
        tau_f_hat = np.asarray(x.tau_f_hat, float)
        init = not self.initialized
        q_hat = q.copy() if init else self.q_hat
        eta_q = qd.copy() if init else self.eta_q

        # 1. torque error τ̃ = τ_d − τ_e, its dirty derivative, F_f = K_p τ̃ + K_d τ̃̇ + τ_e
        tau_t = (np.asarray(x.tau_d, float) - tau_e) * a
        w_tau = tau_t.copy() if init else self.w_tau
        tau_t_dot = derivative_gain(g.tau_dot_cutoff_hz, dt) * (tau_t - w_tau)
        F_f = (g.K_p * tau_t + g.K_d * tau_t_dot + tau_e) * a

        # 2. torque tank, port (q̇, −F_f): F̄_f = λ_f F_f (equ:F_cor); λ_f = λ_f* (τ_f ≤ dt) or a lagged state
        P_f = float(qd @ F_f)
        tf = torque_tank(P_f, self.H_f, tk.torque) if tk.enabled else _NO_TANK
        lag_f = tk.enabled and tk.torque.tau_s > dt
        lam_f = ((1.0 if init else self.lam_f) if lag_f else
                 tf["target"] if init or not tk.enabled else torque_scale(tf["target"], self.lam_f, tk.torque, dt))
        if tk.enabled and P_f <= 0 and self.H_f <= 0:
            lam_f = 0.0  # an empty tank stops paying
        F_bar = lam_f * F_f

        # 3. joint observer output q̂̇ = η_q + β_q q̃; observer tank, port (q̂̇, F̄_f − τ_e): q̂̇̄ = λ_o q̂̇ (equ:q_cor),
        #    λ_o the lagged, reserve-capped state (tanks.py) or, τ_o ≤ dt, the paper's λ_o* (uncompensated)
        q_t = q - q_hat
        qh_dot = eta_q + g.beta_q * q_t
        P_o = float((qh_dot * a) @ (F_bar - tau_e * a))
        to = observer_tank(P_o, self.H_o, tk.observer) if tk.enabled else _NO_TANK
        lag_o = tk.enabled and tk.observer.tau_s > dt
        lam_o = ((reserve_cap(self.H_o, tk.observer.L) if init else self.lam_o) if lag_o else to["target"])
        if tk.enabled and P_o >= 0 and self.H_o <= 0:
            lam_o = 0.0  # last resort (only outside the reserve condition's envelope)
        qh_dot_bar = lam_o * qh_dot
        qt_dot_bar = qd - qh_dot_bar
        rate_f = torque_rate(lam_f, P_f, tf["beta"]) if tk.enabled else 0.0
        rate_o = observer_rate(lam_o, P_o, to["beta"]) if tk.enabled else 0.0

        # 4. η̇_q (equ:joint_ob) and q̂̈̄ = d/dt(λ_o q̂̇) = λ_o (η̇_q + β_q (q̇ − q̂̇)) + λ̇_o q̂̇ (λ̇_o: the rate of
        #    the applied state, known at this sample: the controller compensates it, tanks.py)
        spring = g.K * (th - q[2:])
        tau_in = tau_e + np.concatenate([self.u_prev[:2] * s1, spring + tau_f_hat])
        eta_q_dot = np.linalg.solve(M, tau_in - C @ eta_q - grav + g.K_q * q_t)
        lam_f_next = lam_f + dt * lam_rate(lam_f, tf["target"], tk.torque.tau_s, dt) if lag_f else lam_f
        lam_o_next, lam_o_dot, nu_o_next = (
            observer_scale_next(lam_o, to["target"], self.H_o + dt * rate_o, tk.observer, dt,
                                0.0 if init else self.nu_o) if lag_o else (lam_o, 0.0, 0.0))
        qh_ddot_bar = lam_o * (eta_q_dot + g.beta_q * (qd - qh_dot)) + lam_o_dot * qh_dot

        # 5. r = M q̂̈̄ + C q̂̇̄ + g − K_v q̃̇̄ − F̄_f; direct drive S₁u = S₁ r (equ:u_direct); θ_d (equ:desire_th)
        r = M @ qh_ddot_bar + C @ qh_dot_bar + grav - g.K_v * qt_dot_bar - F_bar
        u_direct = r[:2] * s1
        sgn = smooth_sign(qt_dot_bar[2:], g.sgn_eps)
        theta_d = np.where(c > 0, q[2:] + (-g.k_g * sgn - tau_f_hat + r[2:]) / g.K, th)

        # 6. desired-input observer (equ:joint_des_ob) on the prefiltered command θ_d,f (critically damped,
        #    ω_θ), with θ̈_d,f as its model term; e ≡ 0 from a consistent start
        w = 2.0 * np.pi * g.theta_d_filter_hz
        th_f = theta_d.copy() if init else self.theta_d_f
        th_f_dot = thd.copy() if init else self.theta_d_f_dot
        th_f_ddot = w * w * (theta_d - th_f) - 2.0 * w * th_f_dot
        theta_hat_d = th_f.copy() if init else self.theta_hat_d
        eta_e = th_f_dot.copy() if init else self.eta_e
        e = th_f - theta_hat_d
        thh_dot = eta_e + g.beta_e * e
        eta_e_dot = th_f_ddot + g.K_e * e / g.B
        e_dot = th_f_dot - thh_dot

        # 7. sliding law (equ:u_sea); θ̈_r is the exact derivative of θ̇_r = θ̂̇_d − α_θΔθ̂ (equ:closed-loop2)
        dth = th - theta_hat_d
        dth_dot = thd - thh_dot
        s = dth_dot + g.alpha_theta * dth
        th_r_ddot = eta_e_dot + g.beta_e * e_dot - g.alpha_theta * dth_dot
        u_sea = c * (spring + g.B * th_r_ddot - g.K_s * s - g.K_theta * dth)
        u = np.concatenate([u_direct, u_sea])

        # 8. storage H̄ (equ:wholeH) of this sample, then the explicit-Euler updates
        qa = qt_dot_bar * a
        z, sc, dc = (thd - eta_e) * c, s * c, dth * c
        parts = np.array([0.5 * qa @ M @ qa, 0.5 * z @ (g.B * z), 0.5 * sc @ (g.B * sc),
                          0.5 * dc @ ((2 * g.alpha_theta * g.K_s + g.K_theta) * dc), 0.0])
        parts[4] = parts[:4].sum() + self.H_f + self.H_o
        tank = np.array([self.H_f, self.H_o, tf["gamma"], tf["alpha"], tf["beta"], lam_f,
                         to["gamma"], to["alpha"], to["beta"], lam_o, P_f, P_o])
        new = {
            "q_hat": q_hat + dt * qh_dot, "eta_q": eta_q + dt * eta_q_dot, "w_tau": w_tau + dt * tau_t_dot,
            "theta_hat_d": theta_hat_d + dt * thh_dot, "eta_e": eta_e + dt * eta_e_dot,
            "theta_d_f": th_f + dt * th_f_dot, "theta_d_f_dot": th_f_dot + dt * th_f_ddot,
            "lam_f": lam_f_next, "lam_o": lam_o_next, "nu_o": nu_o_next, "u_prev": u,
            "H_f": self.H_f + dt * rate_f, "H_o": self.H_o + dt * rate_o,
        }
        return Command(u, theta_d * c, F_bar, qh_dot_bar, tank, parts, 0), new


_NO_TANK = {"gamma": 1.0, "alpha": 1.0, "beta": 1.0, "target": 1.0}
