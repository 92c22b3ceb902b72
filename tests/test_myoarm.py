"""MyoArm-24 build, coupling matrix, the two backends and the muscle torque τ_h = Gᵀ qfrc_actuator."""

import mujoco
import numpy as np
import pytest
import torch

from atp_warp.sim import myoarm
from atp_warp.sim.backends import BackendConfig, SingleBackend


def _reset_states(rng, n: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """n random reset states (qpos inside the coordinates' ranges, qvel) through the coupling G, float32."""
    info = myoarm.info()
    q = np.stack([info.G @ rng.uniform(info.range_h[:, 0] + 0.2, info.range_h[:, 1] - 0.2) for _ in range(n)])
    qd = np.stack([info.G @ rng.uniform(-1.5, 1.5, 4) for _ in range(n)])
    return torch.tensor(q, dtype=torch.float32), torch.tensor(qd, dtype=torch.float32)


def test_build_counts_and_names(myoarm_model):
    m = myoarm_model
    assert (m.nq, m.nv, m.nu, m.neq) == (15, 15, 24, 11)
    assert tuple(m.actuator(i).name for i in range(m.nu)) == myoarm.MUSCLES
    tendons = {m.tendon(i).name for i in range(m.ntendon)}
    assert set(myoarm.LIGAMENTS) <= tendons and m.ntendon == 28
    joints = {m.joint(i).name for i in range(m.njnt)}
    assert "pro_sup_r" not in joints and "flexion_r" not in joints
    # forearm and hand stay, welded, with their mass
    assert m.body("radius_r").mass > 0.2 and m.body_weldid[m.body("lunate_r").id] == m.body_weldid[m.body("ulna_r").id]


def test_coupling_matrix_satisfies_equalities(myoarm_model):
    """Drive the equality-constrained model to rest at a pose; the solved 15 joints equal G q_h."""
    m, info = myoarm_model, myoarm.info()
    assert info.G.shape == (15, 4)
    rng = np.random.default_rng(1)
    q_h = rng.uniform(info.range_h[:, 0] + 0.2, info.range_h[:, 1] - 0.2)
    q15 = info.G @ q_h
    d = mujoco.MjData(m)
    d.qpos[:] = q15
    mujoco.mj_forward(m, d)
    # equality residuals of the model's own constraint rows vanish at G q_h
    eq_rows = d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert eq_rows.sum() == 11
    np.testing.assert_allclose(d.efc_pos[eq_rows], 0.0, atol=1e-12)
    # and every coupled joint stays inside its range over the whole independent range box
    for corner in np.array(np.meshgrid(*info.range_h)).reshape(4, -1).T:
        q = info.G @ corner
        assert np.all(q >= info.jnt_range[:, 0] - 1e-9) and np.all(q <= info.jnt_range[:, 1] + 1e-9)


def test_batched_matches_single_after_200_steps(batched4):
    """Same controls ⇒ qpos within 1e-4 rad after 200 steps (mujoco-warp on Warp CPU vs mujoco C)."""
    b = batched4
    info = myoarm.info()
    rng = np.random.default_rng(0)
    q0 = np.stack([info.G @ rng.uniform(info.range_h[:, 0] + 0.3, info.range_h[:, 1] - 0.3) for _ in range(4)])
    b.reset(qpos=q0)
    singles = [SingleBackend() for _ in range(4)]
    for w, s in enumerate(singles):
        s.reset(qpos=q0[w])
    ctrl = rng.uniform(0, 1, (200, 4, 24))
    for k in range(200):
        b.step(torch.tensor(ctrl[k], dtype=torch.float32))
        for w, s in enumerate(singles):
            s.step(ctrl[k, w][None])
    q_b = b.qpos.numpy()
    q_s = np.concatenate([s.qpos.numpy() for s in singles])
    moved = np.abs(q_s - q0).max()
    assert moved > 0.02, "the test must move the arm"
    np.testing.assert_allclose(q_b, q_s, atol=1e-4)
    np.testing.assert_allclose(b.ten_length.numpy(), np.concatenate([s.ten_length.numpy() for s in singles]), atol=1e-4)


def test_masked_reset_only_touches_chosen_worlds(batched4_any):
    b = batched4_any
    b.reset()
    for _ in range(5):
        b.step(torch.full((4, 24), 0.7))
    before = b.qpos.clone()
    act_before = b.act.clone()
    mask = torch.tensor([False, True, False, True])
    new_q = torch.zeros(4, 15)
    new_q[:, 14] = 1.0  # elbow at 1 rad (coupling-consistent: elbow is independent)
    b.reset(mask, qpos=new_q)
    assert torch.equal(b.qpos[~mask], before[~mask]) and torch.equal(b.act[~mask], act_before[~mask])
    assert torch.allclose(b.qpos[mask], new_q[mask]) and torch.all(b.act[mask] == 0)
    # the outputs of the reset worlds are recomputed at the new state: compare with mujoco C
    s = SingleBackend()
    s.reset(qpos=new_q[1].numpy())
    np.testing.assert_allclose(b.ten_length[1].numpy(), s.ten_length[0].numpy(), rtol=1e-5)
    np.testing.assert_allclose(b.actuator_force[1].numpy(), s.actuator_force[0].numpy(), rtol=2e-3, atol=1e-3)  # float32


def test_muscle_strength_scales_force(batched4_any):
    b = batched4_any
    b.reset()
    b.step(torch.full((4, 24), 0.5))
    b.set_muscle_strength(torch.tensor([1.0, 2.0, 0.5, 1.0]))
    b.reset(qpos=torch.zeros(4, 15), act=torch.full((4, 24), 0.4))
    f = b.actuator_force.numpy()
    np.testing.assert_allclose(f[1], 2.0 * f[0], rtol=1e-5)
    np.testing.assert_allclose(f[2], 0.5 * f[0], rtol=1e-5)
    s = SingleBackend()  # strength 1 is the compiled model's muscle (gain and bias F_max differ for one muscle)
    s.reset(qpos=np.zeros(15), act=np.full(24, 0.4))
    np.testing.assert_allclose(f[0], s.actuator_force[0].numpy(), rtol=2e-3, atol=1e-3)
    b.set_muscle_strength(1.0)


def test_muscle_torque_by_virtual_work():
    """τ_h = Gᵀ qfrc_actuator equals the finite-difference virtual work Σ_a F_a ∂l_a/∂q_h of the muscle forces.

    MuJoCo's actuator length for a tendon transmission is the tendon length l_a(q), and the actuator force
    F_a acts along it: the work of a variation δq_h is Σ_a F_a (l_a(G(q_h+δq_h)) − l_a(G q_h)).
    """
    s = SingleBackend(BackendConfig())
    info = myoarm.info()
    rng = np.random.default_rng(3)
    q_h = rng.uniform(info.range_h[:, 0] + 0.3, info.range_h[:, 1] - 0.3)
    s.reset(qpos=info.G @ q_h, act=rng.uniform(0.1, 0.9, 24))
    F = s.actuator_force.numpy()[0].copy()
    tau_h = myoarm.muscle_torque(s.qfrc_actuator.numpy()[0])
    assert np.abs(tau_h).max() > 1.0
    m, d = s.mjm, mujoco.MjData(s.mjm)

    def lengths(qh):
        d.qpos[:] = info.G @ qh
        mujoco.mj_fwdPosition(m, d)
        return d.actuator_length.copy()

    h = 1e-6
    fd = np.array([(F @ (lengths(q_h + h * e) - lengths(q_h - h * e))) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(tau_h, fd, rtol=1e-4, atol=1e-4)
    # torch input gives the same numbers
    np.testing.assert_allclose(myoarm.muscle_torque(torch.from_numpy(s.qfrc_actuator.numpy()[0])).numpy(), tau_h)


def test_reset_outputs_match_a_full_forward(batched4_any):
    """After a masked reset to a moving, activated state, everything the observation and τ_h read (tendon
    length and velocity, actuator force, qfrc_actuator) equals mujoco C's full mj_forward at that state."""
    b = batched4_any
    info = myoarm.info()
    rng = np.random.default_rng(3)
    q_h = rng.uniform(info.range_h[:, 0] + 0.2, info.range_h[:, 1] - 0.2)
    qd_h = rng.uniform(-2.0, 2.0, 4)
    act = rng.uniform(0.1, 0.9, 24)
    rows = lambda v: torch.tensor(np.tile(v, (4, 1)), dtype=torch.float32)  # noqa: E731
    b.reset()
    b.step(torch.full((4, 24), 0.3))
    b.reset(torch.tensor([False, False, True, False]), qpos=rows(info.G @ q_h), qvel=rows(info.G @ qd_h), act=rows(act))
    s = SingleBackend()
    s.reset(qpos=info.G @ q_h, qvel=info.G @ qd_h, act=act)
    assert np.abs(s.ten_velocity.numpy()).max() > 0.01 and np.abs(s.actuator_force.numpy()).max() > 1.0
    for name, tol in (("ten_length", 1e-5), ("ten_velocity", 1e-4), ("actuator_force", 2e-3), ("qfrc_actuator", 2e-3)):
        ref = getattr(s, name)[0].numpy()
        np.testing.assert_allclose(getattr(b, name)[2].numpy(), ref, rtol=tol, atol=tol * np.abs(ref).max(), err_msg=name)


def test_lean_reset_equals_mujoco_warp_reset_data(batched4_any):
    """The backend's masked reset (state only + the observed outputs) against mujoco_warp.reset_data + the same
    state + a full forward, from the same history (one world diverged to NaN): same outputs right after the
    reset and the same trajectory over the next steps, the NaN world clean again, unmasked worlds untouched."""
    import mujoco_warp as mjw
    import warp as wp

    b = batched4_any
    rng = np.random.default_rng(5)
    rows = lambda f: torch.tensor(np.stack([f() for _ in range(4)]), dtype=torch.float32)  # noqa: E731
    q, qd = _reset_states(rng)
    act = rows(lambda: rng.uniform(0.1, 0.9, 24))
    mask = torch.tensor([True, True, False, True])
    ctrl = torch.tensor(rng.uniform(0, 1, (8, 4, 24)), dtype=torch.float32)
    fields = ("qpos", "qvel", "act", "ten_length", "ten_velocity", "actuator_force", "qfrc_actuator")

    def history():
        b.reset()
        for k in range(3):
            b.step(ctrl[k])
        b.qvel[1] = float("nan")  # world 1 diverges and is reset below
        b.step(ctrl[3])
        assert not torch.isfinite(b.qpos[1]).all()

    def after(reset):
        history()
        reset()
        out = [{f: getattr(b, f).clone() for f in fields}]
        for k in range(4, 8):
            b.step(ctrl[k])
            out.append({f: getattr(b, f).clone() for f in fields})
        return out

    def reference():
        mask_wp = wp.array(mask.numpy(), dtype=bool, device=b.device)
        with wp.ScopedDevice(b.device):
            mjw.reset_data(b.m, b.d, reset=mask_wp)
            for name, v in (("qpos", q), ("qvel", qd), ("act", act)):
                t = getattr(b, name)
                t.copy_(torch.where(mask[:, None], v, t))
            mjw.forward(b.m, b.d)

    lean, ref = after(lambda: b.reset(mask, qpos=q, qvel=qd, act=act)), after(reference)
    for k, (x, y) in enumerate(zip(lean, ref)):
        for f in fields:
            np.testing.assert_allclose(x[f][mask].numpy(), y[f][mask].numpy(), rtol=1e-5, atol=1e-5,
                                       err_msg=f"{f} after {k} steps")
            assert torch.isfinite(x[f][mask]).all()
        np.testing.assert_array_equal(x["qpos"][~mask].numpy(), y["qpos"][~mask].numpy())
    assert (lean[-1]["qpos"][mask] - q[mask]).abs().max() > 1e-3  # the steps moved the reset worlds


def test_compact_reset_equals_the_full_one(batched4, batched4_compact):
    """The compact reset batch (reset worlds gathered, outputs computed aside, scattered back) gives the same
    outputs as the reset over every world, with per-world muscle strength (gathered model parameters), leaves
    the other worlds' outputs as they were, and falls back to the full path when more worlds reset than fit."""
    rng = np.random.default_rng(9)
    q, qd = _reset_states(rng)
    act = torch.tensor(rng.uniform(0.1, 0.9, (4, 24)), dtype=torch.float32)
    ctrl = torch.tensor(rng.uniform(0, 1, (3, 4, 24)), dtype=torch.float32)
    strength = torch.tensor([1.0, 1.7, 0.6, 1.2])
    masks = ([False, False, True, False], [True, False, True, True], [True, True, True, True])
    outs = {}
    for b in (batched4, batched4_compact):
        b.set_muscle_strength(strength)
        res = []
        for mask in masks:
            b.reset()
            for k in range(3):
                b.step(ctrl[k])
            before = {f: getattr(b, f).clone() for f in ("ten_length", "actuator_force")}
            m = torch.tensor(mask)
            b.reset(m, qpos=q, qvel=qd, act=act)
            res.append({f: getattr(b, f).clone() for f in ("qpos", "ten_length", "ten_velocity", "actuator_force",
                                                           "qfrc_actuator")})
            for f, v in before.items():  # the worlds that did not reset keep their outputs (of the last step, as
                assert torch.equal(getattr(b, f)[~m], v[~m])  # on mujoco C), on either path
        b.set_muscle_strength(1.0)
        outs[b.reset_batch] = res
    assert batched4.reset_batch == 0 and batched4_compact.reset_batch == 3
    for mask, full, compact in zip(masks, outs[0], outs[3]):
        m = torch.tensor(mask)
        for f in full:
            np.testing.assert_allclose(compact[f][m].numpy(), full[f][m].numpy(), rtol=1e-6, atol=1e-6, err_msg=f)
    assert not torch.allclose(outs[3][1]["actuator_force"][0], outs[3][1]["actuator_force"][3])


def test_captured_reset_with_device_branches_equals_the_eager_one(batched4_compact):
    """The masked reset as one recorded graph (Warp's CPU capture, with the two ``capture_if`` branches the CUDA
    graph has) gives bitwise the eager result, whichever branch the mask takes at replay: none (no world), the
    side batch (1 and 3 worlds), every world (4 > reset_batch); the branch is read at replay, not at capture."""
    from atp_warp.sim.backends import BackendConfig, BatchedBackend

    graph = BatchedBackend(BackendConfig(nworld=4, device="cpu", reset_batch=3, graph=True))
    assert graph._graph_reset is not None and batched4_compact._graph_reset is None
    rng = np.random.default_rng(4)
    q, qd = _reset_states(rng)
    ctrl = torch.tensor(rng.uniform(0, 1, (4, 3, 4, 24)), dtype=torch.float32)
    fields = ("qpos", "qvel", "ten_length", "ten_velocity", "actuator_force", "qfrc_actuator")
    masks = ([False] * 4, [False, True, False, False], [True, False, True, True], [True] * 4)
    got = {}
    for b in (batched4_compact, graph):
        b.reset()
        got[b] = []
        for k, mask in enumerate(masks):
            for c in ctrl[k]:
                b.step(c)
            before = {f: getattr(b, f).clone() for f in fields}
            b.reset(torch.tensor(mask), qpos=q, qvel=qd)
            got[b].append(({f: getattr(b, f).clone() for f in fields}, before))
    m = torch.tensor(masks[2])
    after, before = got[graph][2]
    assert not torch.equal(after["ten_length"][m], before["ten_length"][m])  # recomputed for the reset worlds
    assert torch.equal(after["ten_length"][~m], before["ten_length"][~m])  # kept for the other one
    assert all(torch.equal(got[graph][0][0][f], got[graph][0][1][f]) for f in fields)  # empty mask: untouched
    for (e, _), (g, _) in zip(got[batched4_compact], got[graph]):
        for f in fields:
            assert torch.equal(e[f], g[f]), f


def test_reset_branches_allocate_no_memory(batched4_compact, monkeypatch):
    """CUDA refuses memory allocations inside conditional graph bodies (Warp raises at capture), so neither
    branch of the masked reset may allocate once its scratch buffers exist: counted at Warp's allocator, over
    both branches of the backend (mujoco_warp's tendon / transmission / actuation would allocate three arrays)."""
    import warp as wp
    from warp._src import types as wpt

    b = batched4_compact
    news = []
    real = wpt.array._init_new
    monkeypatch.setattr(wpt.array, "_init_new", lambda self, *a, **k: (news.append(a[1]), real(self, *a, **k))[1])
    with wp.ScopedDevice(b.device):
        b._compact_outputs()
        b._full_outputs()
    assert news == []
    with wp.ScopedDevice(b.device):  # the same stages without the kept buffers do allocate (the counter works)
        b._mjw.fwd_actuation(b.m, b.d)
    assert news


def test_observation_kernel_equals_the_torch_observation(batched4):
    """ImitationTask's Warp observation kernel (mujoco-warp backend) against its torch twin fill_observation on
    the same states: clips and phases differ per world, one world carries a non-finite velocity (→ 0)."""
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions

    cfg = TaskConfig.from_yaml()
    task = ImitationTask(batched4, resolve_motions("synthetic/reach"), cfg, seed=3)
    gen = torch.Generator().manual_seed(0)
    for k in range(4):
        task.step(torch.rand(4, 24, generator=gen) * 2 - 1)
        if k == 2:
            batched4.qvel[1, 3] = float("inf")
        got, ref = task.observations(), task._observations_torch(torch.empty(4, 162))
        np.testing.assert_array_equal(got.numpy(), ref.numpy())
        assert torch.isfinite(got).all() and (k != 2 or (got[1, 15 + 3] == 0 and got[1, 75 + 3] == 0))
    assert len(set(task.clip.tolist())) > 1


def test_adapt_sigma_kernel_equals_the_torch_update(batched4):
    """The adaptive σ, ē update on the mujoco-warp backend (sums of the evaluation kernel, one-thread kernel, in
    place) against its torch twin ``_adapt_sigma`` from the same state: all worlds finite, one non-finite (left
    out of the means), none finite (ē kept); the σ_p floor binds, σ_ṗ follows ē."""
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions

    task = ImitationTask(batched4, resolve_motions("synthetic/reach"), TaskConfig.from_yaml(sigma_p_min=0.2999),
                         seed=5)
    names = ("ebar_p", "ebar_v", "sigma_p", "sigma_v")
    gen = torch.Generator().manual_seed(2)
    for k in range(6):
        a = torch.rand(4, 24, generator=gen)
        batched4.step(a)
        task.frame += 1
        task.episode_length += 1
        if k == 2:
            batched4.qpos[2, 5] = float("nan")
        if k == 4:
            batched4.qvel[:, 0] = float("nan")
        ev = task._evaluate(a)
        assert int(ev[2].sum()) == {2: 1, 4: 4}.get(k, 0)
        before = {n: getattr(task, n).clone() for n in names}
        task._adapt_sigma(ev[0], ev[1], ~ev[2])
        ref = {n: getattr(task, n).clone() for n in names}
        for n in names:
            getattr(task, n).copy_(before[n])  # in place: the Warp kernels hold views of these tensors
        task._adapt_sigma_warp()
        for n in names:
            assert float(getattr(task, n)) == pytest.approx(float(ref[n]), rel=1e-6, abs=0.0), (k, n)
        if k == 4:
            assert float(task.ebar_p) == pytest.approx(float(before["ebar_p"]), rel=1e-6)  # no finite world: kept
        assert float(task.sigma_p) == pytest.approx(0.2999) and float(task.sigma_v) < 30.0
        task.reset_worlds(ev[6] | ev[7])


def test_evaluation_kernel_equals_the_torch_evaluation(batched4):
    """ImitationTask's Warp evaluation kernel (errors, finite check, reward, |e_h|², termination, time-out)
    against its torch twin on the same post-physics states: one world non-finite, one past the termination
    bound, one at its episode limit."""
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions

    cfg = TaskConfig.from_yaml(terminate_err_rad=0.01, max_episode_s=0.03)
    task = ImitationTask(batched4, resolve_motions("synthetic/reach"), cfg, seed=4)
    gen = torch.Generator().manual_seed(1)
    seen = torch.zeros(3, dtype=torch.bool)
    for k in range(12):
        a = (0.5 + 0.5 * (torch.rand(4, 24, generator=gen) * 2 - 1)).clamp(0, 1)
        batched4.step(a)
        task.frame += 1
        task.episode_length += 1
        if k == 3:
            batched4.qpos[2, 5] = float("nan")
        got, ref = task._evaluate(a), task._evaluate_torch(a)
        for name, x, y in zip(("mse_p", "mse_v", "nan", "reward", "a_norm", "sq_err_h", "terminated", "time_out"),
                              got, ref):
            np.testing.assert_allclose(x.numpy(), y.numpy(), rtol=2e-6, atol=1e-7, err_msg=name)
        nan, term, tout = ref[2], ref[6], ref[7]
        seen |= torch.stack([nan.any(), (term & ~nan).any(), tout.any()])
        task.reset_worlds(term | tout)
    assert seen.all(), seen


@pytest.mark.parametrize("noise, weight, rsi", [(0.0, "uniform", True), (0.1, "duration", True),
                                                (0.1, "uniform", False)])
def test_rsi_kernel_equals_the_torch_reset(batched4, noise, weight, rsi):
    """The control step's reset on the mujoco-warp backend (rsi_kernel staging the starts, then the backend's
    reset) against its torch twin ``reset_worlds`` from the same uniforms and mask: the clip (uniform or by
    duration, edge uniforms 0 and 1⁻ included), phase, episode clock and the reset state, q = G·clamp(q_h,ref +
    noise) or p_r; the other worlds untouched."""
    from atp_warp.tasks.imitation import RSI_DRAWS, ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions

    cfg = TaskConfig.from_yaml(rsi_noise_rad=noise, rsi_clip_weight=weight)
    task = ImitationTask(batched4, resolve_motions("synthetic/reach") + resolve_motions("synthetic/free_motion"),
                         cfg, seed=7, rsi=rsi)
    b, gen = batched4, torch.Generator().manual_seed(3)
    fields = ("qpos", "qvel", "act", "ten_length", "actuator_force")
    for k in range(4):
        task.step(torch.rand(4, 24, generator=gen) * 2 - 1)
        mask = torch.tensor([[True, False, True, True], [False, True, False, False], [True] * 4,
                             [False, False, True, True]][k])
        u = torch.rand(4, RSI_DRAWS, generator=gen)
        u[0, :2], u[1, :2] = 0.0, 1.0 - 2.0**-24
        state = [t.clone() for t in (task.clip, task.frame, task.episode_length)]
        phys = {f: getattr(b, f).clone() for f in ("qpos", "qvel", "act")}
        task.reset_worlds(mask, u=u)
        ref = [t.clone() for t in (task.clip, task.frame, task.episode_length)]
        ref_b = {f: getattr(b, f).clone() for f in fields}
        for t, s in zip((task.clip, task.frame, task.episode_length), state):
            t.copy_(s)
        b.reset(torch.ones(4, dtype=torch.bool), **phys)
        before = {f: getattr(b, f).clone() for f in fields}
        task._u_buf, task._u_next = u[None], 0  # the next slab is u
        task.reset_done(mask)
        for got, want in zip((task.clip, task.frame, task.episode_length), ref):
            assert torch.equal(got, want), k
        for f in fields:
            np.testing.assert_allclose(getattr(b, f)[mask].numpy(), ref_b[f][mask].numpy(), rtol=1e-5, atol=2e-6,
                                       err_msg=f)
            assert torch.equal(getattr(b, f)[~mask], before[f][~mask]), f  # (before: outputs of the restore)
        assert (task.episode_length[mask] == 0).all() and (rsi or (task.frame[mask] == 0).all())
    if rsi:
        assert len(set(task.clip.tolist())) > 1 and int(task.frame.max()) > 0


def test_env_step_on_mujoco_warp_issues_few_torch_ops(batched4):
    """On the mujoco-warp backend the env step's work is Warp kernels: the torch ops left per control step are the
    `valid` flags, `terminated | time_out` and the TensorDict (bench/env_ops.py counts them; each torch op is a
    separate short kernel on a GPU, which is what the env / raw ratio at small world counts pays for)."""
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.opcount import TorchOpCounter
    from atp_warp.tasks.vecenv import MyoArmVecEnv

    cfg = TaskConfig.from_yaml(rsi_noise_rad=0.005, rsi_clip_weight="duration", terminate_err_rad=0.01)
    env = MyoArmVecEnv(ImitationTask(batched4, resolve_motions("synthetic/reach"), cfg, seed=0))
    x = torch.full((4, 24), 5.0)  # saturated excitations and a tight bound: worlds terminate and reset
    before = env.task.episode_length.clone()
    with TorchOpCounter() as ops:
        for _ in range(10):
            env.step(x)
    assert 0 < ops.total <= 4 * 10, ops.ops
    assert float(env.terminations) > 0 and (env.task.episode_length < before + 10).any()  # resets ran


def test_warp_state_wrappers_stay_bound_to_the_task_tensors(batched4):
    """The Warp kernels use wrappers of the task's persistent tensors made once at construction: every writer
    (the torch reset, the torch σ update, the env step, PPO's episode-length setter) must update them in place."""
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.vecenv import MyoArmVecEnv

    env = MyoArmVecEnv(ImitationTask(batched4, resolve_motions("synthetic/reach"),
                                     TaskConfig.from_yaml(terminate_err_rad=0.01), seed=0))
    task = env.task
    for _ in range(3):
        env.step(torch.full((4, 24), 5.0))  # terminations: the Warp reset runs
    task.reset_worlds(torch.tensor([True, False, True, False]))
    ev = task._evaluate(batched4.ctrl)
    task._adapt_sigma(ev[0], ev[1], ~ev[2])
    env.episode_length_buf = torch.randint(0, 5, (4,))
    for k, arr in task._wp_state.items():
        assert arr.ptr == getattr(task, k).data_ptr(), k
    frame = task.frame.clone()
    env.step(torch.zeros(4, 24))
    assert ((task.frame == frame + 1) | (task.episode_length == 0)).all()  # the kernels wrote the task's tensors
