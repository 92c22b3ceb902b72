"""Kinematic map MyoArm q_h ↔ exo q_m (issue 4): f against mj_kinematics of BOTH models, round trips, J against
finite differences, power consistency τ_rᵀq̇_m = τ_hᵀq̇_h, the arm-down singularity and its damping, and the
gravity-compensation baseline against finite differences of the MyoArm potential (virtual work)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from atp_warp.config import BadInput
from atp_warp.sim import myoarm
from atp_warp.sim.exo import kinmap as km
from atp_warp.sim.exo import model as em

RNG = np.random.default_rng(44)


@pytest.fixture(scope="module")
def kmap() -> km.KinMap:
    return km.default_kinmap()


def random_q_h(n: int, min_elv: float = 0.25) -> np.ndarray:
    """Poses inside MyoArm's q_h ranges, shoulder_elv ≥ min_elv (away from the arm-down singularity)."""
    rng_h = myoarm.info().range_h.copy()
    rng_h[1, 0] = max(rng_h[1, 0], min_elv)
    rng_h[1, 1] = min(rng_h[1, 1], 2.8)
    return RNG.uniform(rng_h[:, 0], rng_h[:, 1], (n, 4))


def random_q_m(n: int) -> np.ndarray:
    """Exo poses on f's branch (J1 in range, |J2| < π/2), away from both singularities."""
    lo = np.array([0.2, -0.6, -1.2, 0.05, 0.0])
    hi = np.array([1.5, 1.2, 1.2, 2.2, 0.0])
    return RNG.uniform(lo, hi, (n, 5))


def test_forward_matches_mj_kinematics_of_both_models(kmap):
    """R_exo(f(q_h)) from the exo MJCF = the MyoArm humerus (and ulna) orientation relative to the thorax."""
    m = myoarm.build_model()
    d = mujoco.MjData(m)
    G = myoarm.info().G
    mujoco.mj_kinematics(m, d)
    torso, hum, ulna = (m.body(n).id for n in ("torso", "humerus_r", "ulna_r"))
    Rt = d.xmat[torso].reshape(3, 3)
    rel0 = {b: Rt.T @ d.xmat[b].reshape(3, 3) for b in (hum, ulna)}
    P = km.P_THORAX_EXO
    em_model = em.default_mjmodel()
    de = mujoco.MjData(em_model)
    link3, link4 = em_model.body("link3").id, em_model.body("link4").id
    worst_h = worst_u = 0.0
    for q_h in random_q_h(25, min_elv=0.0):
        d.qpos[:] = G @ q_h
        mujoco.mj_kinematics(m, d)
        de.qpos[:] = kmap.forward(q_h)
        mujoco.mj_kinematics(em_model, de)
        for b, link, _ in ((hum, link3, "h"), (ulna, link4, "u")):
            R_myo = P.T @ (Rt.T @ d.xmat[b].reshape(3, 3)) @ rel0[b].T @ P
            err = np.abs(R_myo - de.xmat[link].reshape(3, 3)).max()
            if b == hum:
                worst_h = max(worst_h, err)
            else:
                worst_u = max(worst_u, err)
    assert worst_h < 1e-9, worst_h  # humerus ↔ exo upper arm
    assert worst_u < 1e-7, worst_u  # ulna ↔ exo forearm (J4 axis written with 8 decimals)


def test_round_trips(kmap):
    for q_m in random_q_m(30):
        assert np.abs(kmap.forward(kmap.inverse(q_m)) - q_m).max() < 1e-9
    for q_h in random_q_h(30):
        assert np.abs(kmap.inverse(kmap.forward(q_h)) - q_h).max() < 1e-9
    assert kmap.forward(np.array([0.7, 0.8, -0.3, 1.1]))[4] == 0.0  # J5 is not mapped


def test_jacobian_matches_finite_differences(kmap):
    h = 1e-6
    for q_h in random_q_h(20):
        J = kmap.jacobian(q_h)
        J_fd = np.column_stack([(kmap.forward(q_h + h * e) - kmap.forward(q_h - h * e)) / (2 * h) for e in np.eye(4)])
        assert np.abs(J - J_fd).max() < 1e-6 * max(1.0, np.abs(J).max())
        assert np.all(J[4] == 0.0) and J[3, 3] == 1.0


def test_power_consistency_away_from_singularity(kmap):
    """τ_r = J⁻ᵀτ_h does the same work as τ_h: τ_rᵀ q̇_m = τ_hᵀ q̇_h (J5 carries nothing)."""
    n_checked = 0
    for q_h in random_q_h(25, min_elv=0.3):
        if kmap.conditioning(q_h) < kmap.damping_threshold:
            continue
        tau_h, qd_h = RNG.normal(size=4) * 10, RNG.normal(size=4)
        tau_r = kmap.torque_to_exo(q_h, tau_h)
        qd_m = kmap.jacobian(q_h) @ qd_h
        assert tau_r @ qd_m == pytest.approx(tau_h @ qd_h, rel=1e-9, abs=1e-9)
        assert tau_r[4] == 0.0
        n_checked += 1
    assert n_checked >= 15


def test_arm_down_singularity_and_damping(kmap):
    """The paper's singularity: J1 = J2 = 0 ⇔ shoulder_elv = 0; conditioning → 0 and τ_r stays bounded."""
    q_h0 = kmap.inverse(np.array([0.0, 0.0, 0.4, 0.9, 0.0]))
    assert abs(q_h0[1]) < 1e-9 and kmap.conditioning(q_h0) < 1e-9
    tau_h = np.array([5.0, 5.0, 5.0, 5.0])
    peak, prev_cond = 0.0, None
    for elv in (0.5, 0.2, 0.1, 0.05, 0.02, 0.005, 1e-4):
        q_h = np.array([0.6, elv, 0.2, 0.9])
        cond = kmap.conditioning(q_h)
        assert prev_cond is None or cond < prev_cond
        prev_cond = cond
        assert cond == pytest.approx(np.sin(elv), rel=0.05, abs=1e-6)  # σ_min(E_h) ≈ sin(shoulder_elv)
        tau_r = kmap.torque_to_exo(q_h, tau_h)
        peak = max(peak, np.abs(tau_r).max())
        undamped = kmap.torque_to_exo(q_h, tau_h, damped=False)
        if cond >= kmap.damping_threshold:
            assert np.allclose(tau_r, undamped)
    assert np.abs(kmap.torque_to_exo(np.array([0.6, 1e-4, 0.2, 0.9]), tau_h, damped=False)).max() > 1e4
    bound = (1 / (2 * kmap.damping_max) + 1.0) * np.abs(tau_h).sum() * 2
    assert peak < bound  # the damped inverse caps the gain near the singularity
    assert kmap.manipulability(np.array([0.6, 1e-4, 0.2, 0.9])) < 1e-3 < kmap.manipulability(np.array([0.6, 1.0, 0.2, 0.9]))


def test_misaligned_elbow_is_rejected():
    p = em.default_params()
    axis = p.axis.copy()
    axis[3] = [0.0, -1.0, 0.0]
    with pytest.raises(BadInput, match="elbow axis"):
        km.KinMap.from_models(exo=dataclasses.replace(p, axis=axis))


def test_gravity_compensation_against_potential(kmap):
    """τ_h,grav = ∂U/∂q_h of MyoArm-24 (central differences of Σ m g·x), τ_r = ∂U(f⁻¹(q_m))/∂q_m (virtual work)."""
    from atp_warp.sim.exo.gravity import MyoArmGravity

    grav = MyoArmGravity(kinmap=kmap)
    h = 1e-6
    for q_h in random_q_h(5, min_elv=0.4):
        tau_h = grav.torque_h(q_h)
        fd = np.array([(grav.potential(q_h + h * e) - grav.potential(q_h - h * e)) / (2 * h) for e in np.eye(4)])
        assert np.abs(tau_h - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())
    for q_m in random_q_m(5):
        tau_r = grav.compensation_exo(q_m)
        U = lambda x: grav.potential(kmap.inverse(x))
        fd = np.array([(U(q_m + h * e) - U(q_m - h * e)) / (2 * h) for e in np.eye(5)])
        assert np.abs(tau_r - fd).max() < 1e-5 * max(1.0, np.abs(fd).max())
        assert tau_r[4] == 0.0
    # arm abducted 90° in the frontal plane: the exo's J1 carries the arm's weight (~ m g r of a ~4 kg arm)
    tau = grav.compensation_exo(np.array([np.pi / 2, 0.0, 0.0, 0.0, 0.0]))
    assert 5.0 < tau[0] < 25.0 and abs(tau[1]) < 0.3 * tau[0]


def test_near_keeps_the_exo_branch_and_the_power(kmap):
    """Both (J1, J2, J3) solutions of f are exact; ``near`` picks the one the exo is on, and J and τ_r on that
    branch keep τ_rᵀ q̇_m = τ_hᵀ q̇_h (E_m at the other branch would not)."""
    n_checked = 0
    for q_h in random_q_h(25, min_elv=0.3):
        if kmap.conditioning(q_h) < kmap.damping_threshold:
            continue
        a = kmap.forward(q_h)
        sols = km._sp2(kmap.b[0], kmap.b[1], kmap.b[2], kmap.humerus_rotation(q_h) @ kmap.b[2])
        o1, o2 = max(sols, key=lambda s: abs(km._wrap(s[0] - a[0])))  # the (J1, J2) pair that is not a's
        b = kmap.forward(q_h, near=np.array([o1, o2, a[2] + np.pi, 0.0, 0.0]))
        assert np.abs(kmap.forward(q_h, near=a) - a).max() < 1e-12
        assert np.abs(km._wrap(b[:2] - [o1, o2])).max() < 1e-9 and np.abs(km._wrap(b[:3] - a[:3])).max() > 0.1
        np.testing.assert_allclose(kmap.exo_rotation(b), kmap.exo_rotation(a), atol=1e-9)  # same upper-arm frame
        tau_h, qd_h = RNG.normal(size=4) * 10, RNG.normal(size=4)
        J_b = kmap.jacobian(q_h, q_m=b)
        tau_r_b = kmap.torque_to_exo(q_h, tau_h, q_m=b)
        assert tau_r_b @ (J_b @ qd_h) == pytest.approx(tau_h @ qd_h, rel=1e-9, abs=1e-9)
        assert np.abs(tau_r_b - kmap.torque_to_exo(q_h, tau_h)).max() > 1e-3  # the branch matters
        n_checked += 1
    assert n_checked >= 10


def _wrapped(d: np.ndarray) -> np.ndarray:
    """An angle difference wrapped to (−π, π] (f and f⁻¹ wrap their outputs; a central difference must not see it)."""
    return (np.asarray(d) + np.pi) % (2 * np.pi) - np.pi


def _fd_forward(kmap, q_h: np.ndarray, q_m: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """[5, 4] central differences of f at q_h on the branch of q_m (``near`` keeps the solution the exo is on)."""
    return np.column_stack([_wrapped(kmap.forward(q_h + h * e, near=q_m) - kmap.forward(q_h - h * e, near=q_m))
                            / (2 * h) for e in np.eye(4)])


def _fd_inverse(kmap, q_m: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """[4, 5] central differences of f⁻¹ at q_m (J5 does not enter f⁻¹: its column must be zero)."""
    return np.column_stack([_wrapped(kmap.inverse(q_m + h * e) - kmap.inverse(q_m - h * e)) / (2 * h)
                            for e in np.eye(5)])


def test_jacobian_and_tau_r_against_finite_differences_on_the_chosen_branch(kmap):
    """The power identity τ_rᵀ q̇_m = τ_hᵀ q̇_h holds on either (J1, J2, J3) branch as long as J and τ_r use the same
    one, so it cannot tell a wrong branch. Here J and τ_r are checked against finite differences of the map itself,
    on the branch forward actually returns (and on the other one, through ``q_m``):

    * J(q_h) = ∂f/∂q_h (central differences of f along that branch);
    * ∂f⁻¹/∂q_m = J⁻¹ on J1..J4 (central differences of the inverse, which must return q_h from either branch) and
      ∂f⁻¹/∂q_m5 = 0;
    * τ_r = J⁻ᵀ τ_h (equ:tau_ref) by virtual work: τ_r = (∂f⁻¹/∂q_m)ᵀ τ_h and J_fdᵀ τ_r = τ_h, τ_r5 = 0."""
    rng = np.random.default_rng(441)
    rng_h = myoarm.info().range_h.copy()
    rng_h[1] = [0.3, 2.8]
    n_checked = 0
    for q_h in rng.uniform(rng_h[:, 0], rng_h[:, 1], (40, 4)):
        if kmap.conditioning(q_h) < 1.5 * kmap.damping_threshold:
            continue  # the damped inverse is not J⁻ᵀ there (tested above)
        a = kmap.forward(q_h)
        if abs(np.cos(a[1])) < 0.3:
            continue  # the exo's own singularity J2 = ±π/2: J is unbounded there
        sols = km._sp2(kmap.b[0], kmap.b[1], kmap.b[2], kmap.humerus_rotation(q_h) @ kmap.b[2])
        o1, o2 = max(sols, key=lambda s: abs(_wrapped(s[0] - a[0])))
        b = kmap.forward(q_h, near=np.array([o1, o2, a[2] + np.pi, 0.0, 0.0]))
        assert np.abs(_wrapped(b[:3] - a[:3])).max() > 0.1  # really the other branch
        tau_h = rng.normal(0.0, 5.0, 4)
        for q_m, J, tau_r in ((a, kmap.jacobian(q_h), kmap.torque_to_exo(q_h, tau_h)),
                              (b, kmap.jacobian(q_h, q_m=b), kmap.torque_to_exo(q_h, tau_h, q_m=b))):
            J_fd = _fd_forward(kmap, q_h, q_m)
            scale = max(1.0, np.abs(J_fd).max())
            np.testing.assert_allclose(J, J_fd, atol=1e-6 * scale, err_msg=f"J at q_h={q_h}, q_m={q_m}")
            assert np.abs(kmap.inverse(q_m) - q_h).max() < 1e-9  # both branches are the same arm pose
            Jinv_fd = _fd_inverse(kmap, q_m)
            assert np.abs(Jinv_fd[:, 4]).max() < 1e-9
            np.testing.assert_allclose(Jinv_fd[:, :4] @ J_fd[:4], np.eye(4), atol=1e-5 * scale)
            t_scale = max(1.0, np.abs(tau_r).max())
            np.testing.assert_allclose(tau_r, Jinv_fd.T @ tau_h, atol=1e-5 * t_scale, err_msg=f"τ_r at {q_m}")
            np.testing.assert_allclose(J_fd.T @ tau_r, tau_h, atol=1e-5 * t_scale)
            assert tau_r[4] == 0.0
        n_checked += 1
    assert n_checked >= 25, n_checked
