"""Passivity of the interaction controller, shown by the energy balance (paper equ:wholeH, tab:passiv).

Every control step the storage H̄ of equ:wholeH (tanks included) is evaluated and the port energy
W = ∫ q̇ᵀτ_e dt integrated; passivity means H̄(t) − H̄(0) ≤ W(t) at all t. Checked over randomised single-joint
SEA scenarios (random gains satisfying the conditions, random plant, contact motion and τ_d) on the batched
Warp path, on the numpy path for the configured scenarios, and shown to FAIL without the tanks where the
command makes the joint do work on the surface (the ablation). Tank formulas against hand computations.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from atp_warp.config import load_config
from atp_warp.control.passivity import conditions, sea1d as S, tanks as T
from atp_warp.control.passivity.gains import Tank, load_gains, load_tanks

DT = 1e-3
TOL_J = 0.01  # J: the numerical residual (float32, Euler, the θ_d-filter lag coupling) stays below ~5 mJ


# --- hand computations -----------------------------------------------------------------------------------

def test_alpha_beta_gamma_hand_values():
    L, d, U = 0.01, 0.04, 1.0
    assert T.alpha(0.0, L, d) == 0.0 and T.alpha(L, L, d) == 0.0
    assert T.alpha(L + d / 2, L, d) == pytest.approx(0.5)  # ½(1 − cos(π/2))
    assert T.alpha(L + d / 4, L, d) == pytest.approx(0.5 * (1 - np.cos(np.pi / 4)))
    assert T.alpha(L + d, L, d) == pytest.approx(1.0) and T.alpha(2.0, L, d) == 1.0
    assert T.beta(U, U) == 1.0 and T.beta(U + 1e-9, U) == 0.0
    assert T.smooth_step(-1e-3, 0.0) == 0.0 and T.smooth_step(1e-9, 0.0) == 1.0
    assert T.smooth_step(0.025, 0.05) == pytest.approx(0.5) and T.smooth_step(-0.01, 0.05) == 0.0
    tk = Tank(U, L, d, 0.5, 0.0)
    # torque tank, passive port (P_f > 0, γ = 1): full F_f, the tank stores β P_f
    r = T.torque_tank(0.2, 0.5, tk)
    assert (r["gamma"], r["target"]) == (1.0, 1.0) and T.torque_rate(1.0, 0.2, r["beta"]) == pytest.approx(0.2)
    # non-passive port (P_f < 0, γ = 0) with the tank in its transition: λ = α, the tank pays α P_f
    r = T.torque_tank(-0.2, L + d / 2, tk)
    assert r["gamma"] == 0.0 and r["target"] == pytest.approx(0.5)
    assert T.torque_rate(r["target"], -0.2, r["beta"]) == pytest.approx(-0.1)
    # observer tank: passive port is P_o < 0
    r = T.observer_tank(-0.3, 1.5, tk)  # full tank (β = 0): keeps λ = 1 but stores nothing
    assert (r["gamma"], r["beta"], r["target"]) == (1.0, 0.0, 1.0) and T.observer_rate(1.0, -0.3, 0.0) == 0.0
    r = T.observer_tank(0.3, 0.0, tk)  # empty tank, non-passive port: observer stopped (λ = 0)
    assert r["target"] == 0.0 and T.observer_rate(0.0, 0.3, r["beta"]) == 0.0


def test_observer_scale_lag_reserve_cap_and_compensated_rate_by_hand():
    """The applied λ_o (tanks.py): lag towards λ*, capped by the reserve c(H) = min(1, H/L) at the next energy;
    the rate the controller compensates is (λ_{k+1} − λ_k)/dt, clipped at −1/τ."""
    tk, dt = Tank(3.0, 1.5, 0.05, 2.0, 0.05, 0.05, 20.0), 1e-3
    assert T.reserve_cap(3.0, 1.5) == 1.0 and T.reserve_cap(0.75, 1.5) == 0.5 and T.reserve_cap(-1.0, 1.5) == 0.0
    assert T.reserve_cap(1e-9, 0.0) == 1.0 and T.reserve_cap(0.0, 0.0) == 0.0
    nxt, rate, nu = T.observer_scale_next(1.0, 0.0, 2.0, tk, dt)  # above L: the lag alone, λ̇ = −λ/τ = −20/s
    assert nxt == pytest.approx(0.98) and rate == pytest.approx(-20.0) and nu == pytest.approx(-20.0)
    nxt, rate, nu = T.observer_scale_next(0.6, 1.0, 0.6, tk, dt)  # below L: the cap H/L = 0.4 binds (rate −200/s)
    assert nxt == pytest.approx(0.4) and rate == pytest.approx(-20.0)  # compensated part clipped at −1/τ
    assert nu == pytest.approx(-200.0)  # the realised rate
    nxt, rate, _ = T.observer_scale_next(0.39, 1.0, 0.9, tk, dt)  # rising under the cap 0.6: the lag, (1 − 0.39)/τ
    assert nxt == pytest.approx(0.39 + 0.61 * 0.02) and rate == pytest.approx(12.2)


def test_second_order_observer_scale_by_hand_and_against_the_closed_form():
    """order 2: ν' = ν + dt(ω²(λ* − λ) − 2ων), λ' = λ + dt ν', ω = 2/τ. One step by hand; a full drop 1 → 0
    follows the critically damped step response λ(t) = (1 + ωt)e^{−ωt}, its rate is continuous (starts at 0)
    and peaks at ω/e = 0.74/τ, inside the −1/τ clip (so the compensation stays exact)."""
    tk, dt = Tank(3.0, 1.5, 0.05, 2.0, 0.05, 0.05, 20.0, order=2), 1e-4
    w = 2.0 / 0.05
    nxt, rate, nu = T.observer_scale_next(0.8, 0.2, 2.0, tk, dt, nu=-3.0)
    nu_hand = -3.0 + dt * (w * w * (0.2 - 0.8) - 2 * w * -3.0)
    assert nu == pytest.approx(nu_hand) and nxt == pytest.approx(0.8 + dt * nu_hand) and rate == pytest.approx(nu_hand)
    lam, nu, rates = 1.0, 0.0, []
    for _ in range(int(0.2 / dt)):
        lam, rate, nu = T.observer_scale_next(lam, 0.0, 2.0, tk, dt, nu)
        rates.append(rate)
    t = 0.2
    assert lam == pytest.approx((1 + w * t) * np.exp(-w * t), abs=2e-3)
    assert abs(rates[0]) < 0.01 * w and min(rates) == pytest.approx(-w / np.e, rel=0.01) and min(rates) > -1 / 0.05
    assert np.max(np.abs(np.diff(rates))) < 0.01 * w  # no step in λ̇ (order 1 steps by 1/τ at once)


def test_torque_scale_rises_limited_and_drops_at_once():
    tk, dt = Tank(1.0, 0.005, 0.05, 0.5, 0.05, rise_s=0.01), 1e-3
    assert T.torque_scale(1.0, 0.0, tk, dt) == pytest.approx(0.1)  # 0 → 1 wanted: +dt/rise_s
    assert T.torque_scale(0.05, 0.0, tk, dt) == pytest.approx(0.05)  # small rise: λ_f*
    assert T.torque_scale(0.2, 0.9, tk, dt) == pytest.approx(0.2)  # drops at once (λ_f ≤ λ_f* always)
    assert T.torque_scale(0.7, 0.3, dataclasses.replace(tk, rise_s=0.0), dt) == 0.7  # rise_s = 0: the paper


def test_controller_compensates_the_rate_of_the_applied_observer_scale():
    """equ:wholeH holds ½q̃̇̄ᵀMq̃̇̄ with q̃̇̄ = q̇ − λ_o q̂̇, so equ:dynamic2 (and with it equ:Hdot_final) needs the
    control law's q̂̈̄ to be the actual rate of change of q̂̇̄ = λ_o q̂̇, λ̇_o included. Along a run in which the
    observer tank drains through its band into the reserve, (q̂̇̄_{k+1} − q̂̇̄_k)/dt must equal the q̂̈̄_k the
    controller used, up to O(dt); an uncompensated drop of λ_o (the former clamp to λ_o*) breaks it by Δλ q̂̇/dt."""
    import sys

    from atp_warp.control.passivity import controller_np as C

    g = load_gains("exo")
    tk = load_tanks(observer={"H0": 1.56})  # 10 mJ above the transition band [1.5, 1.55]
    c = C.PassivityControllerNP(g, tk, DT)
    M = np.diag([0.5, 0.45, 0.03, 0.06, 0.01])
    rec = []

    def prof(frame, event, arg):
        if event == "return" and frame.f_code is C.PassivityControllerNP._compute.__code__:
            rec.append(frame.f_locals["qh_ddot_bar"].copy())

    qhdb, lam = [], []
    sys.setprofile(prof)
    try:
        for k in range(600):
            w = 2 * np.pi * 1.5
            ph = w * k * DT + np.arange(5)
            q, qd = 0.1 * np.sin(ph), 0.1 * w * np.cos(ph)
            out = c.step(C.Sensors(q=q, qd=qd, theta=q[2:], theta_dot=qd[2:], tau_e=2.0 * np.sin(ph),
                                 tau_d=2.0 * np.sin(ph) + 4.0 * np.cos(ph), M=M, C=np.zeros((5, 5)), g=np.zeros(5),
                                 tau_f_hat=np.zeros(3)))
            assert out.flags == 0
            qhdb.append(out.q_hat_dot_bar)
            lam.append(out.tank[9])
    finally:
        sys.setprofile(None)
    qhdb, qhddb, lam = np.array(qhdb), np.array(rec), np.array(lam)
    assert lam.min() < 0.3 and lam[0] == 1.0  # the correction acted (the tank went into its reserve)
    assert np.all(np.diff(lam) >= -DT / tk.observer.tau_s - 1e-12)  # |λ̇_o| ≤ 1/τ: compensable
    mismatch = np.abs(np.diff(qhdb, axis=0) / DT - qhddb[:-1]).max(axis=1)
    lam_term = np.abs(np.diff(lam))[:, None] / DT * np.abs(qhdb[:-1] / np.maximum(lam[:-1, None], 1e-9))
    assert lam_term.max() > 1.0  # λ̇_o q̂̇ reaches > 1 rad/s²: the check would see a missing λ̇ term
    assert mismatch[1:].max() < 0.05 * lam_term.max(), (mismatch.max(), lam_term.max())


@pytest.mark.parametrize("eps", [0.0, 0.05])
def test_tab_passiv_tank_term_nonpositive(eps):
    """tab:passiv: R = −q̇ᵀF̄_f + Ḣ_f(port part) + q̂̇̄ᵀ(F̄_f − τ_e) + Ḣ_o(port part) ≤ 0 in every (γ_f, γ_o)
    case, for the paper's λ* and for any applied λ ∈ [0, 1] (our lagged scale)."""
    tk = Tank(1.0, 0.01, 0.05, 0.5, eps)
    worst = -np.inf
    for P_f, P_o, H_f, H_o, lf, lo in itertools.product([-0.3, -0.01, 0.0, 0.02, 0.4], [-0.4, -0.02, 0.0, 0.01, 0.3],
                                                      [0.0, 0.02, 0.5, 1.2], [0.0, 0.03, 0.5, 1.2],
                                                      [None, 0.0, 0.3, 1.0], [None, 0.0, 0.7, 1.0]):
        f, o = T.torque_tank(P_f, H_f, tk), T.observer_tank(P_o, H_o, tk)
        lam_f = f["target"] if lf is None else lf
        lam_o = o["target"] if lo is None else lo
        R = -lam_f * P_f + T.torque_rate(lam_f, P_f, f["beta"]) + lam_o * P_o + T.observer_rate(lam_o, P_o, o["beta"])
        worst = max(worst, R)
    assert worst <= 1e-15


# --- randomised energy balance on the batched path -----------------------------------------------------------

def _random_worlds(n: int, seed: int, release: bool):
    """n random (gains, plant, command, tanks) satisfying the conditions; ``release``: τ_d in anti-phase with
    the surface velocity (the joint pushes harder while following the receding surface: net work out)."""
    cfg = load_config("sea1d")
    g0 = load_gains("paper_single_joint")
    p0 = S.plant_from_config(cfg, g0)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        sc = lambda lo=0.7, hi=1.5: rng.uniform(lo, hi)  # noqa: E731
        B = rng.uniform(0.03, 0.1)
        g = g0.replace(K_p=0.5 * sc(), K_d=0.05 * sc(), K_v=5 * sc(), K_s=2 * sc(), K_theta=1 * sc(), K_e=4 * sc(), B=B)
        g = dataclasses.replace(g, alpha_theta=5 * sc(), beta_e=30 * sc())
        if not all(c.ok for c in conditions.evaluate(g)):
            continue
        f = rng.uniform(0.4, 0.7)
        pl = dataclasses.replace(p0, M=rng.uniform(0.04, 0.1), B=B, k_c=rng.uniform(1.5, 3.0), b_c=rng.uniform(6, 12),
                                 surf_amp=rng.uniform(0.1, 0.2), surf_freq=f)
        phase = np.pi + rng.uniform(-0.4, 0.4) if release else rng.uniform(0, 2 * np.pi)
        cmd = S.Command(rng.uniform(-0.7, -0.4), rng.uniform(0.2, 0.3), phase, f,
                        ((rng.uniform(0, 0.08), 2 * f, rng.uniform(0, 2 * np.pi)),))
        tk = S.scenario_tanks({"tanks": {"torque": {"H0": rng.uniform(0.02, 0.15)},
                                         "observer": {"H0": rng.uniform(0.02, 0.15)}}}, "test")  # sea1d's tanks
        out.append((g, pl, cmd, tk))
    return out


@pytest.fixture(scope="module")
def batch():
    pytest.importorskip("warp")
    from atp_warp.control.passivity.sea1d_warp import run_batch

    worlds = _random_worlds(6, 11, release=True) + _random_worlds(6, 12, release=False)
    args = [[w[k] for w in worlds] for k in (1, 2, 0)]
    with_tanks = run_batch(*args, [w[3] for w in worlds], 8.0, DT, device="cpu")
    no_tanks = run_batch(*args, [dataclasses.replace(w[3], enabled=False) for w in worlds], 8.0, DT, device="cpu")
    return with_tanks, no_tanks


def test_storage_never_exceeds_port_energy_with_tanks(batch):
    """H̄(t) − H̄(0) ≤ ∫ q̇ᵀτ_e dt + TOL_J at every step, all 12 random worlds (6 of them releasing energy)."""
    r, _ = batch
    assert np.all(r.flags == 0)
    assert np.all(r.viol_max <= TOL_J), r.viol_max
    assert np.all(r.lam_min[:6, 0] < 0.5), r.lam_min  # the torque tank acted (it ran low) in every release world


def test_ablation_without_tanks_violates_passivity(batch):
    """Same releasing worlds without tanks: the joint does net work on the surface, so the storage (which
    stays bounded) exceeds the port energy by far more than the tolerance; with tanks the joint's net work
    out is at most the initial tank energies."""
    r, r0 = batch
    assert np.all(r0.flags == 0)
    assert np.all(r0.viol_end[:6] > 5 * TOL_J), r0.viol_end
    assert np.all(r0.W[:6] < -0.1), r0.W  # energy released into the environment over 8 s
    assert np.all(r.W[:6] > r0.W[:6] + 0.05)  # the tanks cut the release
    # tracking still works without tanks (the violation is not a divergence)
    assert np.all(r0.rmse < 0.1), r0.rmse


def test_numpy_path_energy_balance_configured_scenarios():
    """The hardware (numpy) path on the configured torque-tank scenario: the same inequality, and the net
    work per surface cycle is ≥ −TOL once the tank is depleted, while the no-tank run releases energy."""
    cfg = load_config("sea1d")
    g = load_gains("paper_single_joint")
    pl = S.plant_from_config(cfg, g)
    sc = cfg["scenarios"]["ablation"]
    cmd = S.command_from_config(sc["tau_d"], pl.surf_freq, "test")
    res = {}
    for enabled in (True, False):
        tk = S.scenario_tanks(sc, "test", enabled)
        L = S.simulate(pl, g, tk, cmd, 6.0, DT)
        res[enabled] = S.summarize(L, pl, tk, DT)
        v = L["H_bar"] - L["H_bar"][0] - L["W"]
        if enabled:
            assert v.max() <= TOL_J
            assert L["H_f"].min() < tk.torque.L + tk.torque.delta  # the torque tank was activated
        else:
            assert v[-1] > 0.25  # ≈ 0.15 J released per cycle, 3 cycles
    w1, w0 = res[True]["net_work_per_cycle_j"], res[False]["net_work_per_cycle_j"]
    assert min(w1[1:]) > -TOL_J and max(w0[1:]) < -0.1
    # storage hand check at the start (equilibrium, λ = 1): H̄(0) = H_f(0) + H_o(0)
    assert res[True]["passivity"]["storage_initial_j"] == pytest.approx(0.2, abs=1e-9)


def test_study_command_writes_json_and_plots(tmp_path):
    """The documented study command (in-process): JSON numbers and PNGs of the tracking and ablation runs."""
    import json
    import subprocess
    import sys

    res = S.run_study(tmp_path, scenarios=("tracking", "ablation"), duration=4.0)
    data = json.loads((tmp_path / "sea1d.json").read_text())
    assert data["scenarios"].keys() == res["scenarios"].keys() == {"tracking", "ablation"}
    tr = data["scenarios"]["tracking"]
    assert tr["torque_rmse_nm"] < 0.03 and tr["flags"] == 0
    assert tr["torque_tank"]["time_correction_active_s"] == 0.0 == tr["observer_tank"]["time_correction_active_s"]
    ab = data["scenarios"]["ablation"]
    assert ab["with_tanks"]["passivity"]["max_storage_minus_port_j"] <= TOL_J
    assert ab["without_tanks"]["passivity"]["final_storage_minus_port_j"] > 0.15  # ≈ 0.107 + 0.138 J released
    assert all(w < -0.1 for w in ab["without_tanks"]["net_work_per_cycle_j"][1:])
    assert set(ab["with_tanks"]["torque_tank"]["time_in_state_s"]) == {"empty", "transition", "normal", "full"}
    assert sum(ab["with_tanks"]["torque_tank"]["time_in_state_s"].values()) == pytest.approx(4.0, abs=2e-3)
    for name in ("tracking", "ablation"):
        png = (tmp_path / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    h = subprocess.run([sys.executable, "-m", "atp_warp.control.passivity.sea1d", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert h.returncode == 0 and "--out" in h.stdout
