"""Exoskeleton dynamics (issue 4): numpy float64 vs MuJoCo (1e-5 relative; measured ~1e-15), Warp float32 vs
numpy (float32 tolerance 2e-5 relative; measured ~5e-7), Newton's importer + inverse dynamics as a third
implementation, Ṁ − 2C skew-symmetry by finite differences, energy conservation and the energy balance."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from atp_warp.config import ASSETS, BadInput, load_config
from atp_warp.sim.exo import dynamics as ed
from atp_warp.sim.exo import model as em

RNG = np.random.default_rng(4)
N_POSES = 12


@pytest.fixture(scope="module")
def params() -> em.ExoParams:
    return em.default_params()


@pytest.fixture(scope="module")
def poses(params):
    lo, hi = params.jnt_range[:, 0], params.jnt_range[:, 1]
    return RNG.uniform(lo, hi, (N_POSES, 5)), RNG.uniform(-3.0, 3.0, (N_POSES, 5))


@pytest.fixture(scope="module")
def warp_params(params):
    import warp as wp

    wp.config.quiet = True
    return ed.params_to_warp(params)


def rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(b).max(), 1e-12))


def test_description_is_the_papers_arm(params):
    assert params.total_mass == pytest.approx(7.78, abs=1e-9)  # paper, Experiments
    assert params.joint_names == ("J1", "J2", "J3", "J4", "J5")
    assert np.all(params.torque_limit >= 48.0)
    # worst-case static load of the own weight stays well inside the limits
    worst = max(np.abs(ed.gravity(params, q)).max() for q in [np.array([0, np.pi / 2, 0, 0, 0]),
                                                               np.array([np.pi / 2, 0, 0, 0, 0])])
    assert 5.0 < worst < 0.5 * params.torque_limit.min()
    assert np.all(params.K > 0) and np.all(params.B > 0) and params.dt <= 1e-3


def test_mass_matrix_spd_and_equal_to_mujoco(params, poses):
    model = em.default_mjmodel()
    data = mujoco.MjData(model)
    worst_M = worst_b = 0.0
    for q, qd in zip(*poses):
        data.qpos[:], data.qvel[:] = q, qd
        mujoco.mj_forward(model, data)
        Mref = np.zeros((5, 5))
        mujoco.mj_fullM(model, data, Mref)
        M = ed.mass_matrix(params, q)
        assert np.array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 1e-4
        worst_M = max(worst_M, rel(M, Mref))
        worst_b = max(worst_b, rel(ed.bias(params, q, qd), data.qfrc_bias))
    assert worst_M < 1e-5 and worst_b < 1e-5, (worst_M, worst_b)


def test_coriolis_matrix_skew_and_consistent(params, poses):
    h = 1e-6
    for q, qd in zip(*poses):
        C = ed.coriolis_matrix(params, q, qd)
        Mdot = (ed.mass_matrix(params, q + h * qd) - ed.mass_matrix(params, q - h * qd)) / (2 * h)
        S = Mdot - 2 * C
        assert np.abs(S + S.T).max() < 1e-7 * max(np.abs(S).max(), 1.0)  # paper condition 2
        assert rel(C @ qd + ed.gravity(params, q), ed.bias(params, q, qd)) < 1e-12
        # g is the gradient of the gravitational potential
        U = lambda x: ed.energy(params, ed.ExoState(x, np.zeros(5), x[2:], np.zeros(3)))
        g_fd = np.array([(U(q + h * e) - U(q - h * e)) / (2 * h) for e in np.eye(5)])
        assert np.abs(g_fd - ed.gravity(params, q)).max() < 1e-6


def test_warp_functions_match_numpy(params, poses, warp_params):
    from atp_warp.sim.exo import dynamics_warp as ew

    q, qd = poses
    M, C, g, b = ew.evaluate(warp_params, q, qd)
    for i in range(len(q)):
        assert rel(M[i], ed.mass_matrix(params, q[i])) < 2e-5
        assert rel(C[i], ed.coriolis_matrix(params, q[i], qd[i])) < 2e-5
        assert rel(g[i], ed.gravity(params, q[i])) < 2e-5
        assert rel(b[i], ed.bias(params, q[i], qd[i])) < 2e-5


@pytest.mark.parametrize("method", ["semi_implicit", "rk4"])
def test_batched_equals_single(params, poses, warp_params, method):
    from atp_warp.sim.exo import dynamics_warp as ew

    n, nsteps = 6, 40
    q0, qd0 = poses[0][:n], poses[1][:n] * 0.3
    th0 = q0[:, 2:] + RNG.uniform(-0.02, 0.02, (n, 3))
    u = RNG.uniform(-5, 5, (n, 5))
    tau_e = RNG.uniform(-2, 2, (n, 5))
    tau_f = RNG.uniform(-0.5, 0.5, (n, 3))
    batch = ew.ExoBatch(params, n)
    batch.set_state(q0, qd0, th0, np.zeros((n, 3)))
    batch.u.assign(u.astype(np.float32))
    batch.tau_e.assign(tau_e.astype(np.float32))
    batch.tau_f.assign(tau_f.astype(np.float32))
    batch.step(nsteps, model_friction=True, method=method)
    qb, qdb, thb, thdb = batch.state()
    for i in range(n):
        s = ed.ExoState(q0[i], qd0[i], th0[i], np.zeros(3))
        for _ in range(nsteps):
            s = ed.step(params, s, u[i], tau_e[i], tau_f[i], method=method, model_friction=True)
        assert np.abs(qb[i] - s.q).max() < 1e-4
        assert np.abs(qdb[i] - s.qd).max() < 2e-3 * max(1.0, np.abs(s.qd).max())
        assert np.abs(thb[i] - s.theta).max() < 1e-4
        assert np.abs(thdb[i] - s.theta_d).max() < 2e-3 * max(1.0, np.abs(s.theta_d).max())


def _release_state(params):
    q = np.array([0.6, 0.5, -0.3, 1.0, 0.2])
    return ed.ExoState(q, np.array([1.0, -0.8, 1.5, -1.0, 2.0]), q[2:] + np.array([0.03, -0.02, 0.04]),
                       np.array([0.5, -0.5, 1.0]))


def test_energy_conservation_unforced_frictionless(params, warp_params):
    """Unforced (u = τ_e = τ_f = 0), frictionless chain incl. the SEA springs: energy stays constant.

    RK4 (the default at 1 kHz) keeps it to < 1e-3 of the exchangeable energy (kinetic + spring); semi-implicit
    Euler is first order in (q, q̇) for a configuration-dependent M (not symplectic): its error shrinks ~dt.
    """
    from atp_warp.sim.exo import dynamics_warp as ew

    s0 = _release_state(params)
    E0 = ed.energy(params, s0)
    scale = E0 - ed.energy(params, ed.ExoState(s0.q, np.zeros(5), s0.q[2:], np.zeros(3)))  # T + spring energy
    zero = np.zeros(5)

    def max_err(method, dt, seconds):
        s, err = s0, 0.0
        for _ in range(int(round(seconds / dt))):
            s = ed.step(params, s, zero, dt=dt, method=method)
            err = max(err, abs(ed.energy(params, s) - E0))
        return err / scale

    assert max_err("rk4", 1e-3, 0.5) < 1e-3
    coarse, fine = max_err("semi_implicit", 1e-3, 0.25), max_err("semi_implicit", 2.5e-4, 0.25)
    assert coarse < 0.2 and 3.0 < coarse / fine < 5.5, (coarse, fine)
    batch = ew.ExoBatch(params, 2)
    batch.set_state(s0.q, s0.qd, s0.theta, s0.theta_d)
    Ew0 = batch.energy()
    batch.step(500, method="rk4")
    assert np.abs(batch.energy() - Ew0).max() / scale < 2e-3  # float32
    assert abs(Ew0[0] - E0) < 1e-5 * max(abs(E0), 1.0)


def test_energy_balance_with_inputs(params):
    """dE/dt = q̇ᵀ(S₁u + τ_e + S₂ᵀτ_f) + θ̇ᵀS₂u: the port structure the passivity controller relies on."""
    s = _release_state(params)
    u = np.array([2.0, -1.5, 3.0, -2.0, 1.0])
    tau_e = np.array([-1.0, 0.5, 0.8, -0.3, 0.2])
    tau_f = np.array([0.2, -0.1, 0.05])
    dt = 2e-4
    E0, work = ed.energy(params, s), 0.0

    def power(st):
        return st.qd @ (np.r_[u[:2], 0, 0, 0] + tau_e + np.r_[0, 0, tau_f]) + st.theta_d @ u[2:]

    for _ in range(1000):
        p0 = power(s)
        s = ed.step(params, s, u, tau_e, tau_f, dt=dt, method="rk4")
        work += 0.5 * dt * (p0 + power(s))
    assert abs(ed.energy(params, s) - E0 - work) < 2e-4 * max(abs(work), 1.0)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bad_input_is_one_line(tmp_path):
    cfg = load_config("exo")
    for key, bad in (("stiffness_nm_per_rad", [300.0, 0.0, 100.0]), ("motor_inertia_kgm2", [0.1, -0.1, 0.1]),
                     ("stiffness_nm_per_rad", [300.0, 300.0])):
        c = {**cfg, "sea": {**cfg["sea"], key: bad}}
        with pytest.raises(BadInput, match=key) as e:
            em.load_exo(c)
        assert "\n" not in str(e.value)
    xml = (ASSETS / "exo5.xml").read_text()
    start, end = xml.index('<body name="link5"'), xml.index("</body>", xml.index('<body name="link5"')) + 7
    four = _write(tmp_path, "four.xml", xml[:start] + xml[end:])
    nonpd = _write(tmp_path, "nonpd.xml", xml.replace('diaginertia="0.0060 0.0060 0.0020"',
                                                      'diaginertia="0.0060 0.0060 0.0200"'))
    negative = _write(tmp_path, "neg.xml", xml.replace('mass="1.20" diaginertia="0.0060 0.0060 0.0020"',
                                                       'mass="1.20" diaginertia="0.0060 -0.0060 0.0020"'))
    for path, pattern in ((four, "expected 5 joints"), (nonpd, "inertia"), (negative, "inertia")):
        with pytest.raises(BadInput, match=pattern) as e:
            em.load_exo({**cfg, "description": str(path)})
        assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_params_validation_rejects_non_pd_link_inertia(params):
    """A description compiled elsewhere (no MuJoCo check) with a link inertia violating the triangle rule."""
    model = em.default_mjmodel()
    bad = mujoco.MjModel.from_xml_path(str(params.description))
    bad.body_inertia[model.jnt_bodyid[2]] = [0.001, 0.001, 0.01]
    with pytest.raises(BadInput, match="non-positive-definite"):
        em._check_chain(bad, params.description)


def test_newton_reference_agrees(params, poses):
    """Newton 1.8 (its own MJCF importer, replicated worlds, CRBA + inverse dynamics) as a third implementation."""
    pytest.importorskip("newton")
    from atp_warp.sim.exo.newton_ref import NewtonExoReference

    q, qd = poses[0][:4], poses[1][:4]
    ref = NewtonExoReference(params.description, nworld=4)
    M, g, c = ref.evaluate(q, qd)
    for i in range(4):
        assert rel(M[i], ed.mass_matrix(params, q[i])) < 2e-5
        assert rel(g[i], ed.gravity(params, q[i])) < 2e-5
        assert rel(c[i] + g[i], ed.bias(params, q[i], qd[i])) < 2e-5


def test_eval_kernel_without_bias_gives_the_same_model(params, poses, warp_params):
    """An empty bias array (hw.stack, the anomaly loop) skips C q̇ + g and leaves M, C, g as numpy's."""
    import warp as wp

    from atp_warp.sim.exo import dynamics_warp as ew

    q, qd = poses
    n = len(q)
    M, C = (wp.zeros(n, dtype=ew.mat55) for _ in range(2))
    g = wp.zeros(n, dtype=ew.vec5)
    wp.launch(ew.exo_eval_kernel, dim=n, inputs=[warp_params, wp.array(q.astype(np.float32), dtype=ew.vec5),
                                                 wp.array(qd.astype(np.float32), dtype=ew.vec5), M, C, g,
                                                 wp.zeros(0, dtype=ew.vec5)])
    M, C, g = M.numpy(), C.numpy(), g.numpy()
    for i in range(n):
        assert rel(M[i], ed.mass_matrix(params, q[i])) < 2e-5
        assert rel(C[i], ed.coriolis_matrix(params, q[i], qd[i])) < 2e-5
        assert rel(g[i], ed.gravity(params, q[i])) < 2e-5
