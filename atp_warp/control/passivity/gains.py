"""Gains and tank parameters of the passivity-based controller: ``configs/controller.yaml`` + ``configs/tanks.yaml``.

Joint layout (paper Table dynamic_table): J1, J2 direct drive (S₁ = diag(1,1,0,0,0)), J3..J5 cable SEAs
(S₂ = [0, I₃]). Sizes per joint group:

=====================  =======================  ==========================================================
group                  size                     gains
=====================  =======================  ==========================================================
joint space (J1..J5)   5 (diagonal 5×5)         K_p, K_d, K_v, K_q
cable SEAs (J3..J5)    3 (diagonal 3×3)         K_s, K_θ, K_e; plant K, B
scalars                1                        α_θ, β_e, β_q, k_g, ζ
ours (docs/passivity)  1                        sgn_eps, tau_dot_cutoff_hz, theta_d_filter_hz
=====================  =======================  ==========================================================

The paper allows full gain matrices; diagonal ones are what it uses (and what the conditions in
:mod:`.conditions` are evaluated for: λ of a product of diagonals is the elementwise product). Nothing here
imports Warp: the hardware path (:mod:`.controller_np`) uses these objects directly.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from atp_warp.config import BadInput, load_config

JOINTS: tuple[str, ...] = ("J1", "J2", "J3", "J4", "J5")
NJ = 5
NSEA = 3
DIRECT = np.array([1.0, 1.0, 0.0, 0.0, 0.0])  # diag(S₁)
CABLE = np.array([0.0, 0.0, 1.0, 1.0, 1.0])  # diag(S₂ᵀS₂)


@dataclasses.dataclass(frozen=True, eq=False)
class Gains:
    """One controller gain set (float64 numpy). Symbols and equations of the paper's "Interactive control"."""

    name: str
    active: np.ndarray  # [5] 1/0: joints under control; the others get u = 0
    K_p: np.ndarray  # [5] torque-error gain of F_f = K_p τ̃ + K_d τ̃̇ + τ_e (equ:desire_th) [-]
    K_d: np.ndarray  # [5] torque-error-rate gain of F_f [s]
    K_v: np.ndarray  # [5] damping on the observer velocity error q̃̇ (equ:desire_th, equ:u_direct) [Nm s/rad]
    K_q: np.ndarray  # [5] joint observer stiffness (equ:joint_ob) [Nm/rad]
    K: np.ndarray  # [3] SEA stiffness (seasys) [Nm/rad]
    B: np.ndarray  # [3] SEA motor inertia (seasys) [kg m²]
    K_s: np.ndarray  # [3] sliding gain (equ:u_sea) [Nm s/rad]
    K_theta: np.ndarray  # [3] motor position-error gain K_θ (equ:u_sea) [Nm/rad]
    K_e: np.ndarray  # [3] desired-input observer gain (equ:joint_des_ob) [Nm/rad]
    alpha_theta: float  # α_θ: slope of the sliding surface s = Δθ̂̇ + α_θ Δθ̂ (equ:u_sea) [1/s]
    beta_e: float  # β_e: desired-input observer innovation gain (equ:joint_des_ob) [1/s]
    beta_q: float  # β_q: joint observer innovation gain (equ:joint_ob) [1/s]
    k_g: float  # k_g: gain of the robust term k_g sgn(q̃̇) (equ:desire_th) [Nm]
    zeta: float  # ζ: bound of the friction-estimate error ‖τ_f − τ̂_f‖ (Proposition 1) [Nm]
    sgn_eps: float  # smooth sign tanh(x/ε) of the k_g term; 0 = exact sign [rad/s]
    tau_dot_cutoff_hz: float  # dirty-derivative cutoff for τ̃̇; 0 = backward difference [Hz]
    theta_d_filter_hz: float  # bandwidth of the 2nd-order prefilter of θ_d (desired-input observer) [Hz]
    u_abort_nm: np.ndarray = dataclasses.field(default_factory=lambda: np.full(NJ, np.inf))  # [5] |u| above
    # this is a diverging loop, not a command: safe torque off, flag 4 (controller_np docstring) [Nm]

    def replace(self, **kw: Any) -> "Gains":
        """A copy with some fields changed (arrays broadcast like the config: scalar → every joint)."""
        out = {}
        for k, v in kw.items():
            cur = getattr(self, k)
            out[k] = np.broadcast_to(np.asarray(v, float), cur.shape).copy() if isinstance(cur, np.ndarray) else v
        g = dataclasses.replace(self, **out)
        validate(g)
        return g

    @property
    def direct(self) -> np.ndarray:
        """[5] diag(S₁) restricted to the active joints."""
        return DIRECT * self.active

    @property
    def cable(self) -> np.ndarray:
        """[5] diag(S₂ᵀS₂) restricted to the active joints."""
        return CABLE * self.active


@dataclasses.dataclass(frozen=True)
class Tank:
    """One energy tank (paper: H = t²/2, β from U, α the cosine transition on [L, L + δ])."""

    U: float  # upper storage limit [J]: β = 0 above it
    L: float  # lower limit [J]: α = 0 below it
    delta: float  # width δ of the cosine transition [J]
    H0: float  # initial energy [J]
    eps_w: float  # one-sided smoothing width of γ over the port power [W]; 0 = hard switch
    tau_s: float = 0.0  # lag of the applied λ behind λ* [s]; ≤ dt: λ = λ* (the paper)
    P_max_w: float = 0.0  # design bound of the port power |P| [W] (observer: the reserve condition L ≥ P_max τ)
    rise_s: float = 0.0  # torque tank: the applied λ_f rises at most at 1/rise_s (falls at once); 0 = λ_f* (the paper)
    order: int = 1  # observer tank: order of the lag of λ_o behind λ_o* (1, or 2: critically damped, continuous λ̇_o)


@dataclasses.dataclass(frozen=True)
class TankParams:
    """The torque tank (port (q̇, −F_f)) and the observer tank (port (q̂̇, F̄_f − τ_e))."""

    torque: Tank
    observer: Tank
    enabled: bool = True  # False: the ablation "without tanks" (F̄_f = F_f, q̂̇̄ = q̂̇, tanks frozen)


def _vec(cfg: dict, key: str, n: int, src: str, default: Any = None) -> np.ndarray:
    val = cfg.get(key, default)
    if val is None:
        raise BadInput(f"{src}: missing key '{key}'")
    try:
        arr = np.asarray(val, dtype=float)
    except (TypeError, ValueError):
        raise BadInput(f"{src}: {key} must be numbers, got {val!r}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise BadInput(f"{src}: {key} must be one number or {n} finite numbers, got {val!r}")
    return arr


def _num(cfg: dict, key: str, src: str, default: float | None = None) -> float:
    val = cfg.get(key, default)
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
        raise BadInput(f"{src}: {key} must be one finite number, got {val!r}")
    return float(val)


def validate(g: Gains) -> None:
    """Signs and finiteness (the stability conditions are :func:`.conditions.check`)."""
    src = f"controller gains '{g.name}'"
    act = g.active > 0
    for k in ("K_p", "K_v", "K_q"):
        if np.any(getattr(g, k)[act] <= 0):
            raise BadInput(f"{src}: {k} must be > 0 on every active joint, got {getattr(g, k).tolist()}")
    if np.any(g.K_d < 0):
        raise BadInput(f"{src}: K_d must be >= 0, got {g.K_d.tolist()}")
    for k in ("K", "B", "K_s", "K_theta", "K_e"):
        if np.any(getattr(g, k) <= 0):
            raise BadInput(f"{src}: {k} must be > 0 for every SEA J3..J5, got {getattr(g, k).tolist()}")
    for k in ("alpha_theta", "beta_e", "beta_q"):
        if not getattr(g, k) > 0:
            raise BadInput(f"{src}: {k} must be > 0, got {getattr(g, k)}")
    if not np.all(np.asarray(g.u_abort_nm) > 0):
        raise BadInput(f"{src}: u_abort_nm must be > 0 on every joint, got {np.asarray(g.u_abort_nm).tolist()}")
    if not g.theta_d_filter_hz > 0:
        raise BadInput(f"{src}: theta_d_filter_hz must be > 0, got {g.theta_d_filter_hz}")
    for k in ("k_g", "zeta", "sgn_eps", "tau_dot_cutoff_hz"):
        if not getattr(g, k) >= 0:
            raise BadInput(f"{src}: {k} must be >= 0, got {getattr(g, k)}")


def gains_from_dict(name: str, cfg: dict[str, Any], src: str = "configs/controller.yaml") -> Gains:
    """Build and validate one set (the mapping under ``sets.<name>``)."""
    src = f"{src}: sets.{name}"
    if not isinstance(cfg, dict):
        raise BadInput(f"{src}: expected a mapping")
    names = cfg.get("active", list(JOINTS))
    if not isinstance(names, list) or not names or any(n not in JOINTS for n in names):
        raise BadInput(f"{src}: active must be a non-empty list of {list(JOINTS)}, got {names!r}")
    active = np.array([1.0 if j in names else 0.0 for j in JOINTS])
    plant = cfg.get("plant")
    if plant == "exo":
        from atp_warp.sim.exo.model import default_params

        p = default_params()
        K, B = np.asarray(p.K, float), np.asarray(p.B, float)
    elif isinstance(plant, dict):
        K, B = _vec(plant, "K", NSEA, f"{src}.plant"), _vec(plant, "B", NSEA, f"{src}.plant")
    else:
        raise BadInput(f"{src}: plant must be 'exo' or a mapping {{K: .., B: ..}}, got {plant!r}")
    g = Gains(
        name=name, active=active,
        K_p=_vec(cfg, "K_p", NJ, src), K_d=_vec(cfg, "K_d", NJ, src), K_v=_vec(cfg, "K_v", NJ, src),
        K_q=_vec(cfg, "K_q", NJ, src), K=K, B=B,
        K_s=_vec(cfg, "K_s", NSEA, src), K_theta=_vec(cfg, "K_theta", NSEA, src), K_e=_vec(cfg, "K_e", NSEA, src),
        alpha_theta=_num(cfg, "alpha_theta", src), beta_e=_num(cfg, "beta_e", src),
        beta_q=_num(cfg, "beta_q", src), k_g=_num(cfg, "k_g", src, 0.0), zeta=_num(cfg, "zeta", src, 0.0),
        sgn_eps=_num(cfg, "sgn_eps", src, 0.0), tau_dot_cutoff_hz=_num(cfg, "tau_dot_cutoff_hz", src, 0.0),
        theta_d_filter_hz=_num(cfg, "theta_d_filter_hz", src, 10.0),
        u_abort_nm=_vec(cfg, "u_abort_nm", NJ, src) if "u_abort_nm" in cfg else np.full(NJ, np.inf),
    )
    validate(g)
    return g


def load_gains(name: str = "paper_single_joint", config: str = "controller") -> Gains:
    """Gain set ``sets.<name>`` of ``configs/<config>.yaml``; unknown names are one :class:`BadInput` line."""
    cfg = load_config(config)
    sets = cfg.get("sets") or {}
    if name not in sets:
        raise BadInput(f"configs/{config}.yaml: no gain set '{name}' (have {sorted(sets)})")
    return gains_from_dict(name, sets[name], f"configs/{config}.yaml")


def control_dt(config: str = "controller") -> float:
    """The control period (s) of ``configs/<config>.yaml``."""
    dt = _num(load_config(config), "control_dt_s", f"configs/{config}.yaml", 1e-3)
    if not 0 < dt <= 0.01:
        raise BadInput(f"configs/{config}.yaml: control_dt_s must be in (0, 0.01], got {dt}")
    return dt


def _order(v: Any) -> int:
    """The observer lag's order: 1 or 2 (0 where it is neither, which the caller's check rejects)."""
    return int(v) if not isinstance(v, bool) and isinstance(v, (int, float)) and v in (1, 2) else 0


def tank_from_dict(cfg: dict[str, Any], src: str) -> Tank:
    """One tank; requires 0 ≤ L < L + δ ≤ U and L ≤ H0 (a tank may start anywhere up to U)."""
    if not isinstance(cfg, dict):
        raise BadInput(f"{src}: expected a mapping")
    t = Tank(U=_num(cfg, "U", src), L=_num(cfg, "L", src), delta=_num(cfg, "delta", src),
             H0=_num(cfg, "H0", src), eps_w=_num(cfg, "eps_w", src, 0.0), tau_s=_num(cfg, "tau_s", src, 0.0),
             P_max_w=_num(cfg, "P_max_w", src, 0.0), rise_s=_num(cfg, "rise_s", src, 0.0),
             order=_order(cfg.get("order", 1)))
    if not (t.L >= 0 and t.delta > 0 and t.L + t.delta <= t.U and t.eps_w >= 0 and 0 <= t.H0 <= t.U
            and t.tau_s >= 0 and t.P_max_w >= 0 and t.rise_s >= 0 and t.order in (1, 2)):
        raise BadInput(f"{src}: need 0 <= L, delta > 0, L + delta <= U, 0 <= H0 <= U, eps_w >= 0, tau_s >= 0, "
                       f"P_max_w >= 0, rise_s >= 0, order 1 or 2; got {t}")
    return t


def load_tanks(config: str = "tanks", enabled: bool = True, check: bool = True, **overrides: Any) -> TankParams:
    """Both tanks from ``configs/<config>.yaml``; ``overrides`` like ``torque={"H0": 0.01}`` patch a tank.

    ``check``: the start-up check of the tank conditions (:func:`.conditions.require_tanks`: observer lag
    τ_o > dt and reserve L_o > P_max τ_o) — a violated one is one :class:`BadInput` line with its margin."""
    cfg = load_config(config)
    tanks = {}
    for k in ("torque", "observer"):
        d = dict(cfg.get(k) or {})
        d.update(overrides.get(k, {}))
        tanks[k] = tank_from_dict(d, f"configs/{config}.yaml: {k}")
    out = TankParams(tanks["torque"], tanks["observer"], enabled)
    if check:
        from .conditions import require_tanks

        require_tanks(out, control_dt(), f"configs/{config}.yaml")
    return out
