"""The paper's single-joint SEA study (Results, "Passivity-based Controller"; fig:good_force_tracking,
fig:tank_track, fig:simu_ablation) as one command::

    python -m atp_warp.control.passivity.sea1d --out DIR [--scenario NAME ...] [--duration S] [--config sea1d]

Model: one cable-driven SEA joint, run as J4 of the controller's 5-joint layout (the other joints inactive):

    M q̈ + g(q) = K(θ − q) + τ_e + τ_f,    B θ̈ + K(θ − q) = u        (jointsys, seasys with n = 1)

against a moving contact surface q_s(t) = offset + A sin(2πft) with unilateral Hunt–Crossley contact
(τ_e = −(k p + b p ṗ) for penetration p = q − q_s > 0, clipped to ≤ 0: the surface only pushes). The forced
surface motion injects energy. τ_f is viscous + Coulomb friction; τ̂_f its offline odd-cubic least-squares fit
(the paper's "polynomial fitting"), whose worst error on the fit range must not exceed the gain set's ζ.
Integration: semi-implicit Euler at the control period (1 kHz), controller and plant in lock-step; the port
energy is Σ τ_e,k (q_{k+1} − q_k), i.e. the work the surface does on the joint.

Scenarios (configs/sea1d.yaml): ``tracking`` (tanks never active, torque error → 0), ``torque_tank`` and
``observer_tank`` (one tank starts low and is activated), ``ablation`` (the same periodic command with and
without tanks; net work per surface cycle). Writes ``DIR/sea1d.json`` and ``DIR/<scenario>.png``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

import numpy as np

from atp_warp.cli import Parser, guarded, out_dir, parse_key_values, positive_number
from atp_warp.config import BadInput, atomic_write, load_config

from . import conditions
from .controller_np import STORAGE_FIELDS, TANK_FIELDS, PassivityControllerNP, Sensors
from .gains import Gains, TankParams, load_gains, tank_from_dict
from .tanks import time_in_states

J = 3  # the SEA runs as J4 (index 3); its SEA index is 1


@dataclasses.dataclass(frozen=True)
class SEA1D:
    """Plant, contact and friction parameters of the single-joint study (K and B come from the gain set)."""

    M: float
    mgl: float
    K: float
    B: float
    c_v: float
    c_c: float
    v_s: float
    fit_range: float
    k_c: float
    b_c: float
    surf_offset: float
    surf_amp: float
    surf_freq: float
    fric_poly: tuple[float, float]  # (p1, p3): τ̂_f(v) = p1 v + p3 v³ on the fit range
    fric_err: float  # max |τ_f − τ̂_f| on the fit range (ζ of the fit)

    def friction(self, v):
        """True joint-side friction τ_f(v)."""
        return -(self.c_v * v + self.c_c * np.tanh(v / self.v_s))

    def friction_hat(self, v):
        """τ̂_f(v): the polynomial fit, v clipped to the fit range."""
        v = np.clip(v, -self.fit_range, self.fit_range)
        return self.fric_poly[0] * v + self.fric_poly[1] * v**3

    def surface(self, t):
        """(q_s, q̇_s) of the contact surface at time t."""
        w = 2 * np.pi * self.surf_freq
        return self.surf_offset + self.surf_amp * np.sin(w * t), self.surf_amp * w * np.cos(w * t)

    def contact(self, q, qd, qs, qsd):
        """Unilateral Hunt–Crossley contact torque τ_e on the joint (≤ 0)."""
        p = q - qs
        return np.where(p > 0, np.minimum(-(self.k_c * p + self.b_c * p * (qd - qsd)), 0.0), 0.0)


def _pos(cfg: dict, key: str, src: str, allow_zero: bool = False) -> float:
    v = cfg.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise BadInput(f"{src}: {key} must be a {'non-negative' if allow_zero else 'positive'} number, got {v!r}")
    return float(v)


def plant_from_config(cfg: dict[str, Any], gains: Gains, src: str = "configs/sea1d.yaml") -> SEA1D:
    """:class:`SEA1D` from the study config and the gain set (K, B of J4); fits τ̂_f and checks it against ζ."""
    link, fr, ct = cfg.get("link") or {}, cfg.get("friction") or {}, cfg.get("contact") or {}
    sf = ct.get("surface") or {}
    c_v, c_c, v_s = _pos(fr, "c_v", src, True), _pos(fr, "c_c", src, True), _pos(fr, "v_s", src)
    rng = _pos(fr, "fit_range_rad_s", src)
    v = np.linspace(-rng, rng, 401)
    tau = -(c_v * v + c_c * np.tanh(v / v_s))
    A = np.stack([v, v**3], 1)
    p = np.linalg.lstsq(A, tau, rcond=None)[0]
    err = float(np.max(np.abs(A @ p - tau)))
    if err >= gains.k_g or err > gains.zeta:
        raise BadInput(f"{src}: friction fit error {err:.4g} Nm exceeds zeta = {gains.zeta} of gain set "
                       f"'{gains.name}' (k_g = {gains.k_g})")
    off = sf.get("offset_rad", 0.0)
    if isinstance(off, bool) or not isinstance(off, (int, float)) or not np.isfinite(off):
        raise BadInput(f"{src}: contact.surface.offset_rad must be a number, got {off!r}")
    return SEA1D(M=_pos(link, "M_kgm2", src), mgl=_pos(link, "mgl_nm", src, True), K=float(gains.K[1]),
                 B=float(gains.B[1]), c_v=c_v, c_c=c_c, v_s=v_s, fit_range=rng,
                 k_c=_pos(ct, "k_nm_per_rad", src), b_c=_pos(ct, "b_s_per_rad", src, True),
                 surf_offset=float(off), surf_amp=_pos(sf, "amp_rad", src, True), surf_freq=_pos(sf, "freq_hz", src),
                 fric_poly=(float(p[0]), float(p[1])), fric_err=err)


@dataclasses.dataclass(frozen=True)
class Command:
    """τ_d(t) = bias + amp1 cos(2πf t + phase) (+ optional extra harmonics (amp, freq_hz, phase))."""

    bias: float
    amp1: float
    phase: float
    freq: float
    extra: tuple[tuple[float, float, float], ...] = ()

    def __call__(self, t):
        w = 2 * np.pi * self.freq
        out = self.bias + self.amp1 * np.cos(w * t + self.phase)
        for a, f, ph in self.extra:
            out = out + a * np.cos(2 * np.pi * f * t + ph)
        return out


def pad(plant: SEA1D, q, qd, th, thd, tau_e, tau_d) -> Sensors:
    """The 5-joint controller inputs of the single joint (J4 active; the other joints at rest, M = I there)."""
    q5, qd5, te5, td5 = np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5)
    q5[J], qd5[J], te5[J], td5[J] = q, qd, tau_e, tau_d
    th3, thd3, tf3 = np.zeros(3), np.zeros(3), np.zeros(3)
    th3[J - 2], thd3[J - 2], tf3[J - 2] = th, thd, plant.friction_hat(qd)
    M = np.eye(5)
    M[J, J] = plant.M
    g5 = np.zeros(5)
    g5[J] = plant.mgl * np.sin(q)
    return Sensors(q5, qd5, th3, thd3, te5, td5, M, np.zeros((5, 5)), g5, tf3)


def initial_state(plant: SEA1D, tau_d0: float) -> tuple[float, float, float, float]:
    """In contact with τ_e = τ_d(0) (for τ_d(0) < 0; else at the surface), moving with the surface, the spring
    balancing contact and gravity: (q, q̇, θ, θ̇)."""
    qs, qsd = plant.surface(0.0)
    q0 = qs + max(-tau_d0, 0.0) / plant.k_c
    tau_e0 = float(plant.contact(q0, qsd, qs, qsd))
    return q0, qsd, q0 + (-tau_e0 + plant.mgl * np.sin(q0)) / plant.K, qsd


def simulate(plant: SEA1D, gains: Gains, tanks: TankParams, cmd: Command, duration: float, dt: float,
             every: int = 1) -> dict[str, np.ndarray]:
    """Closed loop (numpy controller) for ``duration`` s; returns per-sample logs (every ``every`` samples).

    Logs: t, q, qd, q_s, tau_e, tau_d, u, theta, theta_d, W (port energy so far, J), the tank fields
    (:data:`~.controller_np.TANK_FIELDS`) and the storage parts (:data:`~.controller_np.STORAGE_FIELDS`).
    """
    ctrl = PassivityControllerNP(gains, tanks, dt)
    q, qd, th, thd = initial_state(plant, float(cmd(0.0)))
    n = int(round(duration / dt))
    keys = ("t", "q", "qd", "q_s", "tau_e", "tau_d", "u", "theta", "theta_d", "W", "flags")
    log: dict[str, list] = {k: [] for k in keys + TANK_FIELDS + STORAGE_FIELDS}
    W = 0.0
    for k in range(n):
        t = k * dt
        qs, qsd = plant.surface(t)
        tau_e = float(plant.contact(q, qd, qs, qsd))
        tau_d = float(cmd(t))
        out = ctrl.step(pad(plant, q, qd, th, thd, tau_e, tau_d), dt)
        if k % every == 0:
            for key, v in zip(keys, (t, q, qd, qs, tau_e, tau_d, out.u[J], th, out.theta_d[J - 2], W, out.flags)):
                log[key].append(v)
            for key, v in zip(TANK_FIELDS, out.tank):
                log[key].append(v)
            for key, v in zip(STORAGE_FIELDS, out.storage):
                log[key].append(v)
        u = out.u[J]
        spring = plant.K * (th - q)
        qdd = (spring + tau_e + plant.friction(qd) - plant.mgl * np.sin(q)) / plant.M
        thdd = (u - spring) / plant.B
        qd += dt * qdd
        thd += dt * thdd
        W += tau_e * dt * qd
        q += dt * qd
        th += dt * thd
    return {k: np.asarray(v) for k, v in log.items()}


def surface_override(plant: SEA1D, d: dict[str, Any] | None, src: str) -> SEA1D:
    """The plant with a scenario's ``surface: {offset_rad, amp_rad, freq_hz}`` (any subset) applied."""
    if not d:
        return plant
    if not isinstance(d, dict) or set(d) - {"offset_rad", "amp_rad", "freq_hz"}:
        raise BadInput(f"{src}: surface must be a mapping of offset_rad, amp_rad, freq_hz; got {d!r}")
    kw = {}
    for key, field in (("offset_rad", "surf_offset"), ("amp_rad", "surf_amp"), ("freq_hz", "surf_freq")):
        if key in d:
            kw[field] = _pos(d, key, f"{src}.surface", allow_zero=key != "freq_hz") if key != "offset_rad" else \
                float(d[key])
    return dataclasses.replace(plant, **kw)


def command_from_config(d: dict[str, Any], freq: float, src: str) -> Command:
    """τ_d(t) of a scenario: ``{bias, amp1, phase}`` at the surface frequency."""
    if not isinstance(d, dict):
        raise BadInput(f"{src}: tau_d must be a mapping {{bias, amp1, phase}}")
    vals = []
    for k in ("bias", "amp1", "phase"):
        v = d.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise BadInput(f"{src}: tau_d.{k} must be a number, got {v!r}")
        vals.append(float(v))
    return Command(vals[0], vals[1], vals[2], freq)


def scenario_tanks(sc: dict[str, Any], src: str, enabled: bool = True, config: str = "sea1d") -> TankParams:
    """configs/tanks.yaml patched by the study's ``tanks`` mapping (configs/<config>.yaml) and then by the
    scenario's (e.g. ``{torque: {H0: 0.1}}``); the tank conditions are checked (BadInput names the violated one)."""
    from .gains import control_dt

    base = load_config("tanks")
    study = load_config(config).get("tanks") or {}
    over = sc.get("tanks") or {}
    if not isinstance(over, dict) or not isinstance(study, dict):
        raise BadInput(f"{src}: tanks must be a mapping")
    out = {}
    for k in ("torque", "observer"):
        d = dict(base.get(k) or {})
        d.update(study.get(k) or {})
        d.update(over.get(k) or {})
        out[k] = tank_from_dict(d, f"{src}: tanks.{k}")
    tanks = TankParams(out["torque"], out["observer"], enabled)
    conditions.require_tanks(tanks, control_dt(), src)
    return tanks


def summarize(L: dict[str, np.ndarray], plant: SEA1D, tanks: TankParams, dt: float,
              transient: float = 2.0) -> dict[str, Any]:
    """The numbers the study reports for one run (see :func:`main`)."""
    t = L["t"]
    err = L["tau_e"] - L["tau_d"]
    m = t >= transient
    period = 1.0 / plant.surf_freq
    ncyc = int(t[-1] // period)
    Wc = [float(np.interp((c + 1) * period, t, L["W"]) - np.interp(c * period, t, L["W"])) for c in range(ncyc)]
    last = t >= t[-1] - period
    viol = L["H_bar"] - L["H_bar"][0] - L["W"]
    out: dict[str, Any] = {
        "torque_rmse_nm": float(np.sqrt(np.mean(err[m] ** 2))),
        "torque_rmse_last_cycle_nm": float(np.sqrt(np.mean(err[last] ** 2))),
        "port_energy_j": float(L["W"][-1]),
        "net_work_per_cycle_j": Wc,
        "passivity": {"max_storage_minus_port_j": float(viol.max()), "final_storage_minus_port_j": float(viol[-1]),
                      "storage_initial_j": float(L["H_bar"][0]), "storage_final_j": float(L["H_bar"][-1])},
        "max_abs_u_nm": float(np.max(np.abs(L["u"]))),
        "flags": int(np.max(L["flags"])),
    }
    if tanks.enabled:
        for key, name, tank in (("H_f", "torque", tanks.torque), ("H_o", "observer", tanks.observer)):
            lam = L["lam_f" if key == "H_f" else "lam_o"]
            out[f"{name}_tank"] = {
                "initial_j": float(L[key][0]), "min_j": float(L[key].min()), "final_j": float(L[key][-1]),
                "time_in_state_s": time_in_states(L[key], tank, dt),
                "time_correction_active_s": float(np.count_nonzero(lam < 0.999) * dt),
            }
    return out


def _shade(ax, t, mask, color, label):
    on = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    for k, (a, b) in enumerate(zip(on[::2], on[1::2])):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=color, alpha=0.25, lw=0, label=label if k == 0 else None)


def plot(name: str, runs: dict[str, dict[str, np.ndarray]], summary: dict[str, Any], path) -> None:
    """PNG in the style of the paper's figures (tracking, tank activation, ablation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if name == "ablation":
        fig, axes = plt.subplots(3, 1, figsize=(8, 8))
        for key, style in (("with_tanks", "-"), ("without_tanks", "--")):
            L = runs[key]
            axes[0].plot(L["t"], L["tau_e"], style, label=f"tau_e {key.replace('_', ' ')}")
        axes[0].plot(runs["with_tanks"]["t"], runs["with_tanks"]["tau_d"], "k:", label="tau_d")
        axes[0].set_ylabel("torque [Nm]")
        axes[0].legend(fontsize=7)
        for key in ("with_tanks", "without_tanks"):
            L = runs[key]
            axes[1].plot(L["t"], L["H_bar"] - L["H_bar"][0] - L["W"], label=f"H - H0 - W, {key.replace('_', ' ')}")
        axes[1].axhline(0, color="k", lw=0.5)
        axes[1].set_ylabel("energy [J]")
        axes[1].legend(fontsize=7)
        w1 = summary["with_tanks"]["net_work_per_cycle_j"]
        w0 = summary["without_tanks"]["net_work_per_cycle_j"]
        x = np.arange(len(w1))
        b1 = axes[2].bar(x - 0.2, w1, 0.4, label="with tanks")
        b0 = axes[2].bar(x + 0.2, w0, 0.4, label="without tanks")
        for bars in (b1, b0):
            axes[2].bar_label(bars, fmt="%.3f", fontsize=6)
        axes[2].axhline(0, color="k", lw=0.5)
        axes[2].set_xlabel("cycle")
        axes[2].set_ylabel("net work in [J]")
        axes[2].legend(fontsize=7)
    else:
        L = runs["run"]
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        axes[0].plot(L["t"], L["tau_d"], "k--", label="tau_d")
        axes[0].plot(L["t"], L["tau_e"], label="tau_e")
        axes[0].plot(L["t"], L["tau_e"] - L["tau_d"], label="error")
        axes[0].set_ylabel("torque [Nm]")
        if name == "torque_tank":
            _shade(axes[0], L["t"], L["lam_f"] < 0.999, "tab:red", "torque tank active")
        if name == "observer_tank":
            _shade(axes[0], L["t"], L["lam_o"] < 0.999, "tab:green", "observer tank active")
        axes[0].legend(fontsize=7)
        axes[1].plot(L["t"], L["H_f"], label="torque tank H_f")
        axes[1].plot(L["t"], L["H_o"], label="observer tank H_o")
        axes[1].plot(L["t"], L["H_bar"] - L["H_bar"][0], label="H - H0 (storage, tanks incl.)")
        axes[1].plot(L["t"], L["W"], "k:", label="W (port energy in)")
        axes[1].set_xlabel("t [s]")
        axes[1].set_ylabel("energy [J]")
        axes[1].legend(fontsize=7)
    fig.suptitle(f"single-joint SEA: {name}")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write(path, buf.getvalue())


SCENARIOS = ("tracking", "torque_tank", "observer_tank", "ablation")


def _override(g: Gains, items: list[str]) -> Gains:
    for k, val in parse_key_values(items, "--gain").items():
        if k not in {f.name for f in dataclasses.fields(Gains)} or k in ("name", "active"):
            raise BadInput(f"--gain {k}: expected NAME=NUMBER with NAME a gain of the set")
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise BadInput(f"--gain {k}={val!r}: not a number")
        g = g.replace(**{k: float(val)})
    return g


def run_study(out_dir, scenarios=SCENARIOS, duration: float | None = None, config: str = "sea1d",
              gain_overrides: list[str] | None = None, plots: bool = True) -> dict[str, Any]:
    """Run the scenarios, write ``sea1d.json`` (+ PNGs) into ``out_dir``; returns the JSON object."""
    from .gains import control_dt

    src = f"configs/{config}.yaml"
    cfg = load_config(config)
    gains = _override(load_gains(cfg.get("gains", "paper_single_joint")), gain_overrides or [])
    conds = conditions.require(gains)  # before any simulation: BadInput (exit 2) names the violated condition
    plant = plant_from_config(cfg, gains, src)
    dt = control_dt()
    T = float(cfg.get("duration_s", 20.0)) if duration is None else float(duration)
    if not np.isfinite(T) or T <= 0:
        raise BadInput(f"duration must be > 0 s, got {T}")
    scs = cfg.get("scenarios") or {}
    tank_conds = []
    for name in scenarios:  # every scenario's tanks pass the tank conditions before anything runs (BadInput)
        if name not in scs:
            raise BadInput(f"{src}: no scenario '{name}' (have {sorted(scs)})")
        tank_conds = conditions.evaluate_tanks(scenario_tanks(scs[name], f"{src}: scenarios.{name}", True, config),
                                               dt)
    result: dict[str, Any] = {
        "gains": gains.name, "control_dt_s": dt, "duration_s": T,
        "conditions": {c.name: {"lhs": c.lhs, "rhs": c.rhs, "margin": c.margin} for c in conds + tank_conds},
        "plant": {k: v for k, v in dataclasses.asdict(plant).items()}, "scenarios": {},
    }
    for name in scenarios:
        if name not in scs:
            raise BadInput(f"{src}: no scenario '{name}' (have {sorted(scs)})")
        sc = scs[name]
        pl = surface_override(plant, sc.get("surface"), f"{src}: scenarios.{name}")
        cmd = command_from_config(sc.get("tau_d"), pl.surf_freq, f"{src}: scenarios.{name}")
        variants = {"with_tanks": True, "without_tanks": False} if name == "ablation" else {"run": True}
        runs, summ = {}, {}
        for key, enabled in variants.items():
            tk = scenario_tanks(sc, f"{src}: scenarios.{name}", enabled, config)
            runs[key] = simulate(pl, gains, tk, cmd, T, dt)
            summ[key] = summarize(runs[key], pl, tk, dt)
        result["scenarios"][name] = summ if name == "ablation" else summ["run"]
        if plots:
            plot(name, runs, summ, f"{out_dir}/{name}.png")
    atomic_write(f"{out_dir}/sea1d.json", json.dumps(result, indent=1, default=float))
    return result


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="python -m atp_warp.control.passivity.sea1d", description=(
        "The paper's single-joint SEA study of the passivity-based controller: moving contact surface with "
        "unilateral contact; scenarios tracking (tanks never active), torque_tank, observer_tank (one tank "
        "activated), ablation (with/without tanks, net work per cycle). Writes DIR/sea1d.json and DIR/<scenario>.png."))
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--scenario", action="append", choices=SCENARIOS, help="run only these (repeatable)")
    ap.add_argument("--duration", type=positive_number, default=None, help="seconds per run (default: the config's)")
    ap.add_argument("--config", default="sea1d", help="study config under configs/ (default sea1d)")
    ap.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                    help="override a gain of the set, e.g. K_v=2.0 (checked against the conditions)")
    ap.add_argument("--no-plots", action="store_true", help="JSON only")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:  # argparse: --help is 0, bad flags are 2 (CONTRACTS §4)
        return int(e.code or 0)
    out_dir(args.out, "--out")
    res = run_study(args.out, tuple(args.scenario or SCENARIOS), args.duration, args.config, args.gain,
                    not args.no_plots)
    brief = {n: (s["with_tanks"]["torque_rmse_nm"], s["without_tanks"]["torque_rmse_nm"]) if n == "ablation"
             else s["torque_rmse_nm"] for n, s in res["scenarios"].items()}
    print(json.dumps({"out": f"{args.out}/sea1d.json", "torque_rmse_nm": brief}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
