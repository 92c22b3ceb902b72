"""DAgger distillation (atp_warp.tasks.distill): the exported policy gives exactly the excitation the student was
fitted with (TorchScript → play.py's numpy path), fitting learns a known mapping, round-0 rollouts are CMC's own
closed loop and later rounds are the student's, and bad arguments are one error line."""

import numpy as np
import pytest
import torch

from atp_warp.control.torque_ref import NumpyPolicy
from atp_warp.sim import myoarm
from atp_warp.tasks import distill
from atp_warp.tasks.imitation import OBS_DIM, TaskConfig
from atp_warp.tasks.policy_io import mean_activation_head


NO_SUPPORT = (0.0, 0.0, 0.0)  # collect's (support_share, support_lo, support_hi)


def _student(seed=0, std=0.05):
    torch.manual_seed(seed)
    actor = distill.make_student(std)
    distill.set_normaliser(actor, np.random.default_rng(seed).normal(1.0, 2.0, (500, OBS_DIM)).astype(np.float32))
    return actor.eval(), mean_activation_head(actor)


def _known_mapping():
    """3 000 observations and a smooth target u(o) in (0, 1)²⁴ that fit must learn; the generator, for more draws."""
    rng = np.random.default_rng(3)
    obs = rng.normal(1.0, 2.0, (3000, OBS_DIM)).astype(np.float32)
    W = rng.normal(0, 0.3, (OBS_DIM, 24)) / np.sqrt(OBS_DIM)
    return rng, obs, (1 / (1 + np.exp(-((obs - 1.0) / 2.0) @ W * 3))).astype(np.float32)


def test_export_gives_the_fitted_excitation():
    actor, head = _student()
    obs = np.random.default_rng(1).normal(1.0, 2.0, (8, OBS_DIM)).astype(np.float32)
    with torch.no_grad():
        want = distill.student_excitation(actor, head, torch.from_numpy(obs)).numpy()
    pol = NumpyPolicy(torch.jit.load(__import__("io").BytesIO(distill.jit_bytes(actor))))
    cfg = TaskConfig.from_yaml()
    got = np.clip(cfg.action_offset + cfg.action_scale * pol(obs), 0, 1)
    np.testing.assert_allclose(got, want, atol=2e-5)
    assert float(head.std.max()) == pytest.approx(0.05)  # the fixed σ, not the PPO default 1.0
    assert 0.02 < want.std()  # not a constant output


def test_fit_learns_a_known_mapping():
    actor, head = _student(seed=2)
    rng, obs, u = _known_mapping()
    losses = distill.fit(actor, head, obs, u, epochs=25, batch=256, lr=1e-3, seed=0)
    assert losses[-1] < 0.1 * losses[0]


def test_cosine_decay_ends_at_its_rate_and_fits_closer():
    """fit's lr_decay: 1 is the constant rate (the same losses as without it); 0.01 falls on the cosine, monotone,
    from lr at the first minibatch to lr / 100 at the last, and still learns the mapping. (Whether it fits DAgger's
    labels closer is measured, docs/design.md; on this toy mapping at 10 passes it does not.)"""
    rng, obs, u = _known_mapping()
    seen = []
    real_step = torch.optim.Adam.step

    def spy(self, *a, **k):
        seen.append(self.param_groups[0]["lr"])
        return real_step(self, *a, **k)

    runs = {}
    for decay in (None, 1.0, 0.01):
        actor, head = _student(seed=2)
        kw = {} if decay is None else {"lr_decay": decay}
        seen.clear()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(torch.optim.Adam, "step", spy)
            runs[decay] = (distill.fit(actor, head, obs, u, epochs=10, batch=256, lr=1e-3, seed=0, **kw), list(seen))
    assert runs[1.0][0] == runs[None][0] and set(runs[1.0][1]) == {1e-3}
    lrs = runs[0.01][1]
    assert len(lrs) == 10 * 12 and lrs[0] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-5)
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))  # monotone
    assert lrs[len(lrs) // 2] == pytest.approx(1e-3 * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * 60 / 119))))
    assert runs[0.01][0][-1] < 0.1 * runs[0.01][0][0]


def test_metric_term_fits_the_directions_the_metric_weighs():
    """fit's metric term: with a B that weighs a few excitation combinations 30× (the way shoulder rotation's
    muscles weigh in CMC's energy metric), the student fitted with κ = 1 misses the label less in ‖B δ‖² than the
    one fitted without it, same data, seed and passes; κ = 0 ignores B (the plain losses)."""
    rng, obs, u = _known_mapping()
    B = rng.normal(0, 1.0, (3000, 4, 24)).astype(np.float32)
    B[:, 0] *= 30.0  # one heavy row per label
    x, b = torch.from_numpy(obs), torch.from_numpy(B)
    weighted, plain = [], []
    for kappa in (0.0, 1.0):
        actor, head = _student(seed=2)
        losses = distill.fit(actor, head, obs, u, epochs=10, batch=256, lr=1e-3, seed=0, metric=B, metric_weight=kappa)
        with torch.no_grad():
            miss = distill.student_excitation(actor, head, x) - torch.from_numpy(u)
        weighted.append(float((torch.einsum("nij,nj->ni", b, miss) ** 2).sum(1).mean()))
        plain.append(float((miss**2).mean()))
        if kappa == 0.0:
            actor, head = _student(seed=2)
            assert distill.fit(actor, head, obs, u, epochs=10, batch=256, lr=1e-3, seed=0) == losses
    with pytest.raises(ValueError, match="metric"):
        distill.fit(actor, head, obs, u, epochs=1, batch=256, lr=1e-3, seed=0, metric_weight=1.0)
    assert weighted[1] < 0.7 * weighted[0], weighted
    assert plain[1] < 0.02  # the mapping's variance is ~0.03: still fitted


def test_cmc_metric_is_the_residual_a_miss_causes(worker):
    """CMC.metric (what distill's metric term weighs): at a state of the clip, B · δ equals the change of the
    coordinates' actuator torque Gᵀ qfrc_actuator that mujoco computes for activations a + δ against a (the muscle
    force is linear in its activation), and with ``weight="energy"`` that change through L⁻¹ (L Lᵀ = GᵀMG)."""
    import mujoco

    from atp_warp.tasks.cmc import CMC, CMCConfig, reference_acceleration

    clip = worker["clips"][0]
    qdd = reference_acceleration(clip, 0.01)
    rng = np.random.default_rng(4)
    for weight in ("torque", "energy"):
        cmc = CMC(CMCConfig(weight=weight, invert_lag=False))
        k = 120
        cmc.reset(clip.qpos[k] + 0.03, clip.qvel[k])
        cmc.excitation(clip.qpos[k], clip.qvel[k], qdd[k])
        m, G = cmc.m, cmc.G
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = cmc.d.qpos, cmc.d.qvel
        a = rng.uniform(0.1, 0.6, m.nu)
        delta = rng.normal(0, 0.05, m.nu)
        tau = []
        for act in (a, a + delta):
            d.act[:] = act
            mujoco.mj_forward(m, d)
            tau.append(G.T @ d.qfrc_actuator)
        want = tau[1] - tau[0]
        if weight == "energy":
            M = np.zeros((m.nv, m.nv))
            mujoco.mj_fullM(m, d, M)
            want = np.linalg.solve(np.linalg.cholesky(G.T @ M @ G), want)
        np.testing.assert_allclose(cmc.metric @ delta, want, rtol=1e-6, atol=1e-9)
        assert np.abs(want).max() > 1e-2


def test_smoothness_term_lowers_the_gain_on_small_changes():
    """fit's CAPS term: on the same data and seed, the student fitted with σ_s = 0.5 changes its excitation less
    under observation changes of that size than the one fitted without it, and still learns the mapping."""
    rng, obs, u = _known_mapping()
    x = torch.from_numpy(obs[:500])
    dx = torch.from_numpy((0.5 * 2.0 * rng.standard_normal((500, OBS_DIM))).astype(np.float32))  # 0.5 std
    gain, fitted = [], []
    for smooth in (0.0, 0.5):
        actor, head = _student(seed=2)
        losses = distill.fit(actor, head, obs, u, epochs=25, batch=256, lr=1e-3, seed=0, smooth=smooth)
        with torch.no_grad():
            a, b = distill.student_excitation(actor, head, x), distill.student_excitation(actor, head, x + dx)
            gain.append(float((a - b).abs().mean()))
            fitted.append(float(((a - torch.from_numpy(u[:500])) ** 2).mean()))
        assert losses[-1] < 0.5 * losses[0]
    assert gain[1] < 0.85 * gain[0], gain  # measured 0.056 against 0.074
    assert fitted[1] < 0.02  # the mapping's variance is ~0.03: still fitted


@pytest.fixture(scope="module")
def worker():
    distill._worker_init("synthetic/lateral_raise_00", 20.0)
    return distill._W


def test_round0_rollouts_are_cmc_and_later_rounds_the_students(worker):
    nq = myoarm.NQ
    idx = slice(4 * nq, 5 * nq)  # observation block p − p_r(next frame) of the 15 joints (fill_observation)
    r0 = distill.collect((0, 120, None, 1.0, 0.6, 0.0, 0.5, 0.0, NO_SUPPORT, 0.0))
    assert r0["obs"].shape == (120, OBS_DIM) and r0["u"].shape == (120, 24) and r0["metric"].shape == (120, 4, 24)
    assert np.abs(r0["metric"]).max(axis=(1, 2)).min() > 0  # CMC's metric at every label
    distill._W["record_metric"] = False  # as distill's workers run without the metric term: the same labels
    try:
        bare = distill.collect((0, 120, None, 1.0, 0.6, 0.0, 0.5, 0.0, NO_SUPPORT, 0.0))
    finally:
        distill._W["record_metric"] = True
    assert bare["metric"] is None
    np.testing.assert_array_equal(bare["u"], r0["u"])
    assert np.all((r0["u"] >= 0) & (r0["u"] <= 1))
    assert r0["student_episodes"] == 0
    assert np.abs(r0["obs"][:, idx]).max() < 0.1   # CMC drove: the arm stayed on the reference
    # a student whose every excitation is 0.5 (zero weights), every episode its own
    actor, _ = _student()
    for p in actor.mlp.parameters():
        torch.nn.init.zeros_(p)
    r1 = distill.collect((1, 120, distill.jit_bytes(actor), 0.0, 0.6, 0.0, 0.5, 0.0, NO_SUPPORT, 0.0))
    assert r1["student_episodes"] >= 1 and r1["student_steps"] > 0
    assert np.sqrt(r1["student_sq_err"] / r1["student_steps"]) > 0.02  # co-contracting at 0.5 drifts off ...
    assert np.abs(r1["obs"][:, idx]).max() > 2 * np.abs(r0["obs"][:, idx]).max()  # ... so its states differ
    assert np.abs(r1["u"] - 0.5).max() > 0.4   # and CMC's labels there are not the student's actions


def test_student_episode_is_plays_rollout(worker):
    """A student episode from the clip's first frame is play.py's rollout of that policy, state for state (the
    expert's labelling reads the state and steps nothing). The policy is the PPO-trained wearer's: the shipped
    one is itself a CMC student, whose excitations are too close to CMC's (0.024) for the last check."""
    from pathlib import Path

    from atp_warp.tasks.cmc import reference_acceleration
    from atp_warp.tasks.playback import track
    from atp_warp.tasks.policy_io import load_policy

    clip, tr, cmc = worker["clips"][0], worker["tr"], worker["cmc"]
    tr.policy = NumpyPolicy(load_policy(Path(__file__).parents[1] / "assets" / "wearer" / "policy.pt"))
    q, qd = clip.qpos, clip.qvel
    obs, lab, err, term, met = distill.episode(tr, cmc, True, q, qd, reference_acceleration(clip, 0.01), 0, q[0], 80,
                                          9.0)
    want = track(clip, tr.policy, seconds=0.8)["_series"]
    assert not term and len(err) == 80
    np.testing.assert_array_equal(err, want["q_h"] - want["q_ref"])
    # an error past ``terminate`` ends the episode at that step, and says so
    _, _, e1, term1, _ = distill.episode(tr, cmc, True, q, qd, reference_acceleration(clip, 0.01), 0, q[0], 80, 1e-9)
    assert term1 and len(e1) == 1
    executed = np.clip(0.5 + 0.5 * tr.policy(obs.astype(np.float64)), 0, 1)
    assert np.abs(lab - executed).mean() > 0.05  # the labels are CMC's, not the policy's own actions


def test_action_noise_perturbs_the_executed_excitations_not_the_labels(worker):
    """DART: with σ > 0 the states drift from the noiseless episode's, the first label (before any noise acted)
    is the same, every label is CMC's u* at its state (relabelled here), and a seed reproduces the episode."""
    from atp_warp.tasks.cmc import reference_acceleration

    clip, tr, cmc = worker["clips"][0], worker["tr"], worker["cmc"]
    actor, _ = _student()
    for p in actor.mlp.parameters():
        torch.nn.init.zeros_(p)  # every excitation 0.5
    tr.policy = NumpyPolicy(torch.jit.load(__import__("io").BytesIO(distill.jit_bytes(actor))))
    q, qd, qdd = clip.qpos, clip.qvel, reference_acceleration(clip, 0.01)
    args = (tr, cmc, True, q, qd, qdd, 0, q[0], 40, 9.0)
    clean = distill.episode(*args)
    noisy = distill.episode(*args, 0.2, np.random.default_rng(5))
    again = distill.episode(*args, 0.2, np.random.default_rng(5))
    np.testing.assert_array_equal(noisy[0], again[0])
    np.testing.assert_array_equal(noisy[1][0], clean[1][0])
    assert np.abs(noisy[2] - clean[2]).max() > 1e-3 and np.abs(noisy[1] - clean[1]).max() > 1e-3
    for by_student in (True, False):  # CMC's own episodes are perturbed too
        e = distill.episode(tr, cmc, by_student, q, qd, qdd, 0, q[0], 40, 9.0, 0.2, np.random.default_rng(6))
        assert np.abs(e[2] - distill.episode(tr, cmc, by_student, q, qd, qdd, 0, q[0], 40, 9.0)[2]).max() > 1e-3
    # the labels are CMC's clean excitations at the visited states: replay the noisy run's executed excitations
    rng, lab = np.random.default_rng(5), []
    from atp_warp.tasks.playback import rollout

    def step(k):
        lab.append(cmc.excitation(q[k], qd[k], qdd[k]))
        u = np.clip(tr.action(q[k + 1], qd[k + 1]) + rng.normal(0.0, 0.2, 24), 0.0, 1.0)
        tr.sim.step(u[None])

    rollout(tr, q, qd, 40, 0, q[0], step=step)
    np.testing.assert_allclose(noisy[1], np.array(lab, np.float32), atol=1e-6)
    # collect draws the noise from its own stream: the same seed starts the same episodes with or without it
    tr.policy = None
    a, b = (distill.collect((3, 30, None, 1.0, 0.1, 0.05, 9.0, sigma, NO_SUPPORT, 0.0)) for sigma in (0.0, 0.2))
    np.testing.assert_array_equal(a["obs"][0], b["obs"][0])
    for k in (10, 20):  # the 0.1-s episodes' later starts: drawn after the noisy steps of the earlier ones
        np.testing.assert_array_equal(a["obs"][k], b["obs"][k])
    assert np.abs(a["obs"][9] - b["obs"][9]).max() > 1e-3


def test_support_carries_the_weight_cmc_does_not_see(worker):
    """β·τ_grav on the arm: the joint forces applied do the work of β·τ_grav(q_h) on the coordinates (Gᵀf, the
    cuff map away from arm-down), CMC's labels are the same function of the state (its excitation at a state with
    and without the force), the supported arm settles above the unsupported one on the lifted coordinate
    and with less summed excitation, and collect draws β from its own stream (the same starts)."""
    clip, tr, cmc = worker["clips"][0], worker["tr"], worker["cmc"]
    q = clip.qpos
    hold = np.repeat(q[150:151], 151, axis=0)  # the raised arm, held still for 1.5 s
    zero = np.zeros_like(hold)
    tr.policy = None
    free = distill.episode(tr, cmc, False, hold, zero, zero, 0, hold[0], 150, 9.0)
    up = distill.episode(tr, cmc, False, hold, zero, zero, 0, hold[0], 150, 9.0, support=0.6)
    d, G = tr.sim.mjd, myoarm.info().G
    want = 0.6 * worker["grav"].torque_h(d.qpos[myoarm.info().independent_idx])
    np.testing.assert_allclose(G.T @ d.qfrc_applied, want, rtol=0.02, atol=1e-3)  # the last period's force,
    assert np.abs(want).max() > 1.0  # recomputed at the state it started from (one period: ~1e-3 off)
    elv = int(np.argmax(np.abs(want)))
    assert up[2][-50:, elv].mean() * np.sign(want[elv]) > free[2][-50:, elv].mean() * np.sign(want[elv]) + 1e-3
    assert up[1][-50:].sum(1).mean() < free[1][-50:].sum(1).mean() - 0.01
    np.testing.assert_array_equal(free[1][0], up[1][0])  # the first label: before the support acted
    u_with = cmc.excitation(hold[0], zero[0], zero[0])  # CMC does not see the applied force
    d.qfrc_applied[:] = 0.0
    np.testing.assert_array_equal(cmc.excitation(hold[0], zero[0], zero[0]), u_with)
    a, b = (distill.collect((3, 30, None, 1.0, 0.1, 0.05, 9.0, 0.0, s, 0.0)) for s in (NO_SUPPORT, (1.0, 0.5, 0.9)))
    for k in (0, 10, 20):
        np.testing.assert_array_equal(a["obs"][k], b["obs"][k])
    assert np.abs(a["obs"][9] - b["obs"][9]).max() > 1e-4


def test_reference_velocity_noise_reaches_the_observation_not_the_labels(worker):
    """σ_v > 0: the observation's reference-velocity block differs from the clean run's by the drawn noise (the
    first step, before any state changed: exactly), CMC's first label is the clean one, and collect draws the
    noise from its own stream (the same starts)."""
    from atp_warp.tasks.cmc import reference_acceleration

    clip, tr, cmc = worker["clips"][0], worker["tr"], worker["cmc"]
    q, qd, qdd = clip.qpos, clip.qvel, reference_acceleration(clip, 0.01)
    tr.policy = None
    clean = distill.episode(tr, cmc, False, q, qd, qdd, 0, q[0], 20, 9.0)
    noisy = distill.episode(tr, cmc, False, q, qd, qdd, 0, q[0], 20, 9.0, ref_vel_noise=0.2,
                            ref_rng=np.random.default_rng(4))
    np.testing.assert_array_equal(noisy[1][0], clean[1][0])
    assert np.abs(noisy[0][0] - clean[0][0]).max() > 1e-3
    # the first observation by hand: the clean state with q̇_ref + the stream's first draw
    tr.reset(q[0], qd[0])
    want = tr.observation(q[1], qd[1] + np.random.default_rng(4).normal(0.0, 0.2, 4)).copy()
    np.testing.assert_allclose(noisy[0][0], want[0], atol=1e-6)
    np.testing.assert_array_equal(noisy[2], clean[2])  # CMC drove: the noise reached only the observation
    a, b = (distill.collect((3, 30, None, 1.0, 0.1, 0.05, 9.0, 0.0, NO_SUPPORT, v)) for v in (0.0, 0.2))
    for k in (0, 10, 20):
        np.testing.assert_array_equal(a["u"][k], b["u"][k])  # same starts, clean labels
    assert np.abs(a["obs"][0] - b["obs"][0]).max() > 1e-3


@pytest.mark.parametrize("argv", [["--rounds", "0"], ["--expert-share", "1.5"], ["--rsi-noise-rad", "2.5"], ["--terminate-rad", "0"],
                                  ["--motions", "nope:nothing"], ["--std", "0"], ["--lr", "nan"],
                                  ["--invert-lag", "2"], ["--horizon-s", "inf"], ["--weight", "newton"],
                                  ["--action-noise", "-0.1"], ["--action-noise", "nan"],
                                  ["--lr-decay", "0"], ["--lr-decay", "1.5"], ["--metric-weight", "-1"],
                                  ["--metric-weight", "nan"], ["--metric-weight", "1", "--invert-lag", "1"],
                                  ["--support-share", "1.5"], ["--support-lo", "0.5", "--support-hi", "0.2"],
                                  ["--support-hi", "nan"], ["--ref-vel-noise", "-1"],
                                  ["--smooth", "-0.1"], ["--omega-per-coordinate", "6,6,20"],
                                  ["--omega-per-coordinate", "6,6,x,20"], ["--omega-per-coordinate", "6,0,20,20"],
                                  ["--device", "nope"]]
                         + ([] if torch.cuda.is_available() else [["--device", "cuda"]]))
def test_bad_arguments(tmp_path, capsys, argv):
    from atp_warp.cli import guarded

    assert guarded(distill.main)(["--out", str(tmp_path / "o"), *argv]) == 2
    assert capsys.readouterr().err.startswith("error: ")
    assert not (tmp_path / "o").exists()


def test_per_coordinate_bandwidth_is_cmcs_gain_per_coordinate():
    """--omega-per-coordinate: CMC's asked acceleration uses each coordinate's own ω (K_p = ω², K_d = 2ω), by hand."""
    from atp_warp.tasks.cmc import CMC, CMCConfig

    w = distill.bandwidth(distill.DistillArgs(out="o", omega_per_coordinate="6,6,20,20"))
    np.testing.assert_array_equal(w, [6.0, 6.0, 20.0, 20.0])
    assert distill.bandwidth(distill.DistillArgs(out="o", omega=12.0)) == 12.0
    cmc = CMC(CMCConfig(omega=w, invert_lag=False))
    q0 = np.array([0.5, 0.8, 0.2, 1.0])
    cmc.reset(q0)
    asked = []
    cmc.allocate = lambda qdd, lo, hi: asked.append(qdd) or np.zeros(24)  # the q̈* handed to the allocation
    cmc.excitation(q0 + 0.01, np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(asked[0], w**2 * 0.01, rtol=1e-9)


def test_weight_reaches_the_workers_expert():
    distill._worker_init("synthetic/lateral_raise_00", 20.0, False, "energy")
    assert distill._W["cmc"].cfg.weight == "energy" and not distill._W["cmc"].cfg.invert_lag


def test_args_checked_without_the_cli(tmp_path):
    with pytest.raises(distill.BadInput, match="weight"):
        distill._check(distill.DistillArgs(out=str(tmp_path / "o"), weight="newton"))


def test_out_must_be_a_writable_folder(tmp_path, capsys):
    from atp_warp.cli import guarded

    (tmp_path / "f").write_text("x")
    assert guarded(distill.main)(["--out", str(tmp_path / "f" / "o")]) == 2
    assert guarded(distill.main)(["--out", str(tmp_path / "f")]) == 2
    assert "not a writable folder" in capsys.readouterr().err


def test_a_tiny_run_writes_its_policy_and_history_every_round(tmp_path):
    """End to end (2 rounds, 1 worker, a few hundred labels): history.json and policy.pt after each round, the last
    one marked finished, the policy loadable for play.py."""
    import json

    from atp_warp.tasks.policy_io import load_policy

    seen = []

    def log(line):  # called after each round's files are written
        seen.append((line, json.loads((tmp_path / "d" / "history.json").read_text())))

    a = distill.DistillArgs(out=str(tmp_path / "d"), motions="synthetic/elbow_flexion_02", rounds=2,
                            steps_per_round=150, horizon_s=0.5, epochs=1, workers=1, metric_weight=1.0)
    distill.distill(a, log=log)
    assert [len(h["rounds"]) for _, h in seen] == [1, 2]
    assert [h["finished"] for _, h in seen] == [False, True]
    assert seen[-1][1]["rounds"][1]["labels"] >= 300
    out = load_policy(tmp_path / "d" / "policy.pt")(torch.zeros(1, distill.OBS_DIM))
    assert out.shape == (1, 24) and torch.isfinite(out).all()
