"""The single-instance numpy controller (hardware path) against the batched Warp one on the same inputs."""

from __future__ import annotations

import numpy as np
import pytest

wp = pytest.importorskip("warp")

from atp_warp.config import load_config  # noqa: E402
from atp_warp.control.passivity import sea1d as S  # noqa: E402
from atp_warp.control.passivity.controller_np import PassivityControllerNP, Sensors  # noqa: E402
from atp_warp.control.passivity.controller_warp import PassivityController  # noqa: E402
from atp_warp.control.passivity.gains import load_gains, load_tanks  # noqa: E402

DT = 1e-3
STATE = ("q_hat", "eta_q", "w_tau", "theta_hat_d", "eta_e", "theta_d_f", "theta_d_f_dot", "lam_f", "lam_o", "nu_o",
         "u_prev", "H_f", "H_o")
INPUTS = (("q", "q"), ("qd", "qd"), ("theta", "theta"), ("theta_dot", "theta_dot"), ("tau_e", "tau_e"),
          ("tau_d", "tau_d"), ("mass_matrix", "M"), ("coriolis_matrix", "C"), ("gravity", "g"),
          ("tau_f_hat", "tau_f_hat"))


def _feed(X, rows: list[Sensors]) -> None:
    for port, field in INPUTS:
        getattr(X, port).assign(np.stack([np.asarray(getattr(r, field), np.float32) for r in rows]))


def _f32(x):
    return np.asarray(x, np.float32).astype(np.float64)


def _sync(wc: PassivityController, ctrls: list[PassivityControllerNP]) -> None:
    """Round every numpy controller's state to float32 and copy it into the matching Warp world."""
    for k in STATE:
        for c in ctrls:
            v = _f32(getattr(c, k))
            setattr(c, k, float(v) if v.ndim == 0 else v)
        getattr(wc, k).assign(np.array([np.asarray(getattr(c, k), np.float32) for c in ctrls]))
    wc.initialized.assign(np.array([int(c.initialized) for c in ctrls], np.int32))


def _round(x: Sensors) -> Sensors:
    """The same sample as the float32 values the Warp twin receives."""
    return Sensors(*(_f32(getattr(x, f)) for f in Sensors.__dataclass_fields__))


def _compare(Y, outs, tol):
    # u = ... + B θ̈_d,f with θ̈_d,f = ω²(θ_d − θ_d,f): float32 rounding of θ_d (~1e-6 rad) is amplified by B ω²
    for name, rel in (("u", 1e-3), ("theta_d", 1e-5), ("F_f_bar", 1e-5), ("q_hat_dot_bar", 1e-5),
                      ("tank", 1e-5), ("storage", 1e-5)):
        got = getattr(Y, name).numpy()
        ref = np.stack([getattr(o, name) for o in outs])
        scale = max(1.0, float(np.abs(ref).max()))
        np.testing.assert_allclose(got, ref, rtol=0, atol=tol * scale + rel * scale, err_msg=name)
    np.testing.assert_array_equal(Y.flags.numpy(), [o.flags for o in outs])


def test_sea1d_replay_step_by_step():
    """Closed loop on the numpy path; at every sample the Warp twin starts from the same state and inputs and
    must produce the same outputs (one step, float32 vs float64), with the tanks activated on the way."""
    cfg = load_config("sea1d")
    g = load_gains("paper_single_joint")
    plant = S.plant_from_config(cfg, g)
    sc = cfg["scenarios"]["ablation"]
    tk = S.scenario_tanks(sc, "test")
    cmd = S.command_from_config(sc["tau_d"], plant.surf_freq, "test")
    ctrl = PassivityControllerNP(g, tk, DT)
    wc = PassivityController(g, tk, 1, device="cpu")
    X, Y = wc.input(), wc.output()
    q, qd, th, thd = S.initial_state(plant, float(cmd(0.0)))
    seen_active = False
    for k in range(2500):
        t = k * DT
        qs, qsd = plant.surface(t)
        te = float(plant.contact(q, qd, qs, qsd))
        x = S.pad(plant, q, qd, th, thd, te, float(cmd(t)))
        if k % 25 == 0:
            _sync(wc, [ctrl])
            x = _round(x)
            _feed(X, [x])
            wc.step(inputs=X, outputs=Y, dt=DT)
            out = ctrl.step(x, DT)
            _compare(Y, [out], 1e-5)
            seen_active |= out.tank[5] < 0.999
        else:
            out = ctrl.step(x, DT)
        spring = plant.K * (th - q)
        qd += DT * (spring + te + plant.friction(qd)) / plant.M
        thd += DT * (out.u[3] - spring) / plant.B
        q += DT * qd
        th += DT * thd
    assert seen_active, "the torque tank never activated: the replay did not cover the tank path"


def test_exo_random_inputs_all_joints():
    """All five joints active (direct drive J1, J2 and SEAs J3..J5): random SPD M, C, g, sensors; three worlds
    with different inputs and tank energies, 40 consecutive steps from a common start (float32 drift small)."""
    rng = np.random.default_rng(3)
    g = load_gains("exo")
    tk = load_tanks(torque={"H0": 0.03}, observer={"H0": 0.04})
    n = 3
    ctrls = [PassivityControllerNP(g, tk, DT) for _ in range(n)]
    wc = PassivityController(g, tk, n, device="cpu")
    X, Y = wc.input(), wc.output()
    A = rng.normal(size=(n, 5, 5)) * 0.2
    M = np.einsum("nij,nkj->nik", A, A) + np.diag([0.5, 0.45, 0.03, 0.06, 0.01])
    for k in range(40):
        rows = []
        for w in range(n):
            ph = 0.05 * k + w
            q = 0.3 * np.sin(ph + np.arange(5))
            qd = 0.5 * np.cos(ph + np.arange(5))
            rows.append(Sensors(q=q, qd=qd, theta=q[2:] + 0.01 * np.sin(ph), theta_dot=qd[2:],
                                tau_e=np.sin(ph + 2 * np.arange(5)), tau_d=0.8 * np.cos(ph + np.arange(5)),
                                M=M[w], C=0.05 * np.outer(qd, qd), g=np.array([3.0, 5.0, -0.5, 1.5, 0.0]) * np.cos(q),
                                tau_f_hat=-0.3 * np.tanh(qd[2:] / 0.02)))
        if k == 0:
            _sync(wc, ctrls)
        rows = [_round(r) for r in rows]
        _feed(X, rows)
        wc.step(inputs=X, outputs=Y, dt=DT)
        outs = [c.step(r, DT) for c, r in zip(ctrls, rows)]
        _compare(Y, outs, 2e-4)
    direct = Y.u.numpy()[:, :2]
    assert np.all(np.abs(direct) > 0), "direct-drive law inactive"
