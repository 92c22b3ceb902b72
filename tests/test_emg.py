"""The EMG study (atp_warp.studies): exo torque → MyoArm joint forces, the EMG proxy, the tasks, gravity support."""

import mujoco
import numpy as np
import pytest

from atp_warp.config import BadInput, load_config
from atp_warp.sim import myoarm


@pytest.fixture(scope="module")
def fmap(myoarm_model):
    from atp_warp.studies.wearer import JointForceMap

    return JointForceMap(myoarm_model)


def _data_at(model, q_h):
    d = mujoco.MjData(model)
    d.qpos[:] = myoarm.info().G @ q_h
    mujoco.mj_forward(model, d)
    return d


POSES = [np.array(p) for p in ([1.2, 1.0, 0.3, 1.2], [0.0, 1.5, 0.2, 0.3], [1.5, 2.2, 0.2, 1.3], [0.6, 0.5, -0.4, 0.8])]


@pytest.mark.parametrize("q_h", POSES)
def test_joint_forces_do_the_virtual_work_of_tau_h(myoarm_model, fmap, q_h):
    """f = J_ω,humᵀ m + τ₄ e_elbow satisfies fᵀ δq15 = τ_hᵀ δq_h for every admissible δq15 = G δq_h:
    by hand (Gᵀ f = τ_h) and by finite differences of the pose map q15(q_h); and it is the moment on the humerus
    plus the elbow couple (mj_applyFT, a second implementation)."""
    G = myoarm.info().G
    rng = np.random.default_rng(0)
    d = _data_at(myoarm_model, q_h)
    for _ in range(3):
        tau_h = rng.normal(0, 3.0, 4)
        f = fmap(d, tau_h)
        np.testing.assert_allclose(G.T @ f, tau_h, atol=1e-9)
        eps = 1e-6
        for k in range(4):
            e = np.zeros(4)
            e[k] = eps
            dq15 = (myoarm.expand_pose(q_h + e) - myoarm.expand_pose(q_h - e)) / (2 * eps)
            assert f @ dq15 == pytest.approx(tau_h[k], abs=1e-6)
        m = fmap.humerus_moment(d, tau_h)
        hum, ulna = myoarm_model.body("humerus_r").id, myoarm_model.body("ulna_r").id
        axis = d.xaxis[myoarm_model.joint("elbow_flexion_r").id]
        f2 = np.zeros(myoarm_model.nv)
        mujoco.mj_applyFT(myoarm_model, d, np.zeros(3), m - tau_h[3] * axis, d.xipos[hum], hum, f2)
        mujoco.mj_applyFT(myoarm_model, d, np.zeros(3), tau_h[3] * axis, d.xipos[ulna], ulna, f2)
        np.testing.assert_allclose(f, f2, atol=1e-10)


def test_exo_torque_maps_to_qh_by_virtual_work():
    """τ_h = Jᵀ τ_m equals the work of τ_m along finite differences of the exo map f (q_m = f(q_h))."""
    from atp_warp.sim.exo.kinmap import default_kinmap
    from atp_warp.studies.wearer import exo_to_qh

    km = default_kinmap()
    rng = np.random.default_rng(1)
    for q_h in POSES:
        tau_m = rng.normal(0, 2.0, 5)
        tau_h = exo_to_qh(km, q_h, tau_m)
        eps = 1e-6
        fd = [tau_m @ (km.forward(q_h + eps * e) - km.forward(q_h - eps * e)) / (2 * eps) for e in np.eye(4)]
        np.testing.assert_allclose(tau_h, fd, atol=1e-5)
        assert tau_h[3] == pytest.approx(tau_m[3])  # J5 (forearm rotation) does no work on MyoArm


def test_cuff_forces_carry_the_arm_like_gravity_itself(myoarm_model, fmap):
    """Supporting the arm with f(τ_h,grav) changes the coupled arm's accelerations as applying the gravity load
    qfrc_bias on every joint does (the null-space part is taken up by the equality constraints)."""
    from atp_warp.sim.exo.gravity import MyoArmGravity

    q_h = POSES[0]
    d = _data_at(myoarm_model, q_h)
    ind = myoarm.info().independent_idx
    tau_g = MyoArmGravity(myoarm_model).torque_h(q_h)
    mujoco.mj_forward(myoarm_model, d)
    loads = {"none": np.zeros(myoarm_model.nv), "bias": d.qfrc_bias.copy(), "cuffs": fmap(d, tau_g)}
    out = {}
    for name, f in loads.items():
        d.qfrc_applied[:] = f
        mujoco.mj_forward(myoarm_model, d)
        out[name] = d.qacc[ind].copy()
    effect = np.linalg.norm(out["bias"] - out["none"])
    assert effect > 1.0  # the gravity load matters
    assert np.linalg.norm(out["cuffs"] - out["bias"]) < 0.02 * effect


def test_emg_proxy_groups_against_hand_computation():
    from atp_warp.studies.emg_proxy import EMGProxy, pct_change, trial_levels

    names = myoarm.info().muscle_names
    cfg = load_config("emg")["emg"]
    rng = np.random.default_rng(2)
    act = rng.uniform(0, 1, (50, 24))
    t = np.arange(1, 51) * 0.01
    ix = {n: names.index(n) for n in names}
    proxy = EMGProxy.from_config(cfg, names)
    assert proxy.groups == ("BB", "TB", "DELT")
    e = proxy.mvc_pct(act)
    np.testing.assert_allclose(e[:, 0], 100 * (act[:, ix["BIClong"]] + act[:, ix["BICshort"]]) / 2)
    np.testing.assert_allclose(e[:, 1], 100 * (act[:, ix["TRIlong"]] + act[:, ix["TRIlat"]] + act[:, ix["TRImed"]]) / 3)
    np.testing.assert_allclose(e[:, 2], 100 * (act[:, ix["DELT1"]] + act[:, ix["DELT2"]] + act[:, ix["DELT3"]]) / 3)
    fmax = np.arange(1.0, 25.0)
    pf = EMGProxy.from_config({**cfg, "weighting": "fmax"}, names, fmax)
    b1, b2 = ix["BIClong"], ix["BICshort"]
    np.testing.assert_allclose(pf.mvc_pct(act)[:, 0], 100 * (fmax[b1] * act[:, b1] + fmax[b2] * act[:, b2]) / (fmax[b1] + fmax[b2]))
    lv = trial_levels(proxy, act, t, (0.2, 0.4))  # samples t = 0.20 … 0.40
    sel = (t > 0.195) & (t < 0.405)
    assert sel.sum() == 21
    np.testing.assert_allclose(lv, e[sel].mean(0))
    pc = pct_change([10.0, 5.0, 3.0], [20.0, 10.0, 0.5], floor_pct=1.0)
    assert pc["per_trial"] == [-50.0, -50.0, None] and pc["below_floor"] == 1
    assert pc["mean"] == pytest.approx(-50.0) and pc["n"] == 2
    assert pc["change_of_means"] == pytest.approx(100 * (6.0 / 10.1667 - 1), rel=1e-3)


def test_tasks_are_deterministic_repetitions_inside_the_ranges():
    from atp_warp.studies.emg_tasks import make_trial, parse_protocol, parse_tasks

    cfg = load_config("emg")
    tasks = parse_tasks(cfg, cfg["emg"]["groups"])
    proto = parse_protocol(cfg)
    settle_s, hold_s, lead_s = (float(cfg["protocol"][k]) for k in ("static_settle_s", "static_hold_s", "dynamic_lead_s"))
    assert [t.kind for t in tasks] == ["static"] * 3 + ["dynamic"] * 2
    for t in tasks:
        a, b, c = (make_trial(t, proto, s, r, 100.0) for s, r in ((0, 0), (0, 0), (0, 1)))
        np.testing.assert_array_equal(a.clip.qpos, b.clip.qpos)
        assert not np.array_equal(a.clip.qpos, c.clip.qpos)  # repetitions differ
        assert a.window_s[1] == pytest.approx(a.clip.duration)
        t_clip = np.arange(a.clip.num_frames) / a.clip.fps
        if t.kind == "static":
            assert np.abs(a.clip.qpos - t.pose).max() <= proto.pose_jitter_rad + proto.sway_rad + 1e-9
            # EMG after the settling time, over the hold (configs/emg.yaml protocol), nothing else
            assert a.window_s == pytest.approx((settle_s, settle_s + hold_s))
        else:  # starts and ends at the low pose and reaches the high one
            np.testing.assert_allclose(a.clip.qpos[0], a.clip.qpos[-1], atol=1e-9)
            assert np.abs(a.clip.qpos - t.high).min(axis=0).max() <= proto.pose_jitter_rad + 1e-6
            # EMG over everything after the lead-in: the clip holds the start pose until window_s[0] and moves
            # right after it, so the window starts exactly with the first movement
            assert a.window_s[0] == pytest.approx(lead_s)
            lead = t_clip <= lead_s + 1e-9
            assert np.abs(a.clip.qpos[lead] - a.clip.qpos[0]).max() < 1e-12
            assert np.abs(a.clip.qpos[t_clip <= lead_s + 0.1] - a.clip.qpos[0]).max() > 1e-4


STATIC_TASKS = ["task1", "task2", "task3"]


def test_the_premise_covers_every_static_task():
    from atp_warp.studies.emg import premise_holds, static_tasks, support_premise

    assert [t.key for t in static_tasks(load_config("emg"))] == STATIC_TASKS  # the parametrisation below
    with pytest.raises(BadInput, match="no static task 'task4'"):
        support_premise(tasks=["task4"])  # a dynamic one
    with pytest.raises(BadInput, match="no tasks given"):
        support_premise(tasks=[])
    with pytest.raises(BadInput, match="not the string"):
        support_premise(tasks="task1")
    assert not premise_holds({}) and premise_holds({"a": {"change": -0.021}})
    assert not premise_holds({"a": {"change": -0.3}, "b": {"change": -0.02}})  # exactly 2 %: not lower by more


@pytest.mark.parametrize("task", STATIC_TASKS)
def test_gravity_support_lowers_activation(task):
    """The study's premise at the static holds, for its fixed wearer (configs/emg.yaml ``wearer_policy``, the H100
    policy of 2026-12-13): carrying the study's fraction (30 %) of the arm's weight lowers the wearer's summed
    activation by more than 2 % against no support. Measured −37 %, −4 %, −24 % on tasks 1–3 (2026-12-13), −26 %,
    −4 %, −25 % in session 14. It is a property of the human model, not of the torque source: the least summed
    activation that holds tasks 2 and 3 changes by −0.6 % and +0.04 % with the support
    (``bench/emg_support_bound.py``), so the wearer's drop there is co-contraction relaxed; the CPU stop-gap
    policy failed task 1 as a wearer (−0.2 %) and so do the DAgger students (H: task 1 −0.5 %; F: task 3 −0.6 %),
    which is why the wearer is fixed (docs/emg.md "The wearer")."""
    from atp_warp.studies.emg import (SUPPORT_MIN_DROP, assistance_fraction, static_sum_activation, support_premise,
                                      wearer_policy)

    cfg = load_config("emg")
    alpha = assistance_fraction(cfg)
    assert alpha == pytest.approx(0.3)
    pose = cfg["tasks"][task]["pose"]
    w = wearer_policy(cfg)
    none, supported = static_sum_activation(pose, 0.0, w), static_sum_activation(pose, alpha, w)
    assert supported < (1 - SUPPORT_MIN_DROP) * none, f"{task}: summed activation {none:.3f} -> {supported:.3f} with support"
    if task == "task1":  # support_premise gives these numbers
        assert support_premise(w, tasks=[task])[task] == {"none": none, "supported": supported,
                                                          "change": supported / none - 1.0}


class _StepSpy:
    """What MuJoCo is handed at every physics step of one MjData (``mj_step`` wrapped for the test): the applied
    joint forces qfrc_applied [nv] and the largest |xfrc_applied| (body wrenches, a second way to push the arm)."""

    def __init__(self, monkeypatch, data: mujoco.MjData):
        self.qfrc: list[np.ndarray] = []
        self.xfrc: list[float] = []
        real = mujoco.mj_step

        def spy(m, d, *args, **kw):
            if d is data:
                self.qfrc.append(d.qfrc_applied.copy())
                self.xfrc.append(float(np.abs(d.xfrc_applied).max()))
            return real(m, d, *args, **kw)

        monkeypatch.setattr(mujoco, "mj_step", spy)

    def clear(self) -> None:
        self.qfrc.clear()
        self.xfrc.clear()


def test_gravity_condition_delivers_the_fraction_through_the_exo(monkeypatch):
    """Gravity condition end to end (pipeline → refiner → passivity controller → simulated exo → cuffs → arm):
    after the start-up the arm receives ≈ α τ_h,grav on shoulder_elv, the coordinate that carries the arm.

    The elbow gets less than asked: measured 0.55–0.74 × α τ_h,grav with the H100 policy of 2026-12-13 (1.0 ×
    with the stop-gap policy, whose elbow held still): the arm's ~1.3 Hz elbow motion (std 0.015 rad) against the
    J4 SEA's friction and the exoskeleton forearm's own weight (docs/emg.md). Bounded here, not hidden.

    What reaches the arm is read at MuJoCo's own door (every mj_step's qfrc_applied): in the gravity condition the
    log's τ_h is Gᵀ of what was applied (mean over the period); the no_exo trial run next on the same wearer (whose
    qfrc_applied still holds the last cuff forces) applies exactly zero at every one of its physics steps."""
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.studies.emg_tasks import make_trial, parse_protocol, parse_tasks
    from atp_warp.studies.wearer import Assistance, Wearer, run_trial
    from atp_warp.tasks.policy_io import load_policy

    from atp_warp.studies.emg import wearer_policy

    cfg = load_config("emg")
    task = parse_tasks(cfg, cfg["emg"]["groups"])[0]
    proto = parse_protocol(cfg)
    trial = make_trial(task, proto, 0, 0, 100.0)
    pol = NumpyPolicy(load_policy(wearer_policy(cfg)))  # the study's wearer (the gravity source uses no policy)
    w = Wearer(pol)
    spy = _StepSpy(monkeypatch, w.d)
    G = myoarm.info().G
    nsub = w.cfg.nsubsteps
    lam = []  # the torque tank's applied scale λ_f after every period (run_trial's probe)
    log = run_trial("gravity", w, trial.clip, Assistance(load_config("pipeline"), pol), alpha=0.3,
                    probe=lambda k, step: lam.append((k, step.loop.ctrl.ctrl.lam_f)))
    n = len(log.t)
    assert [k for k, _ in lam] == list(range(n))
    assert min(v for _, v in lam[n // 2:]) == 1.0  # a smooth gravity reference leaves the tank its energy: in full
    assert len(spy.qfrc) == n * nsub
    applied = (np.array(spy.qfrc) @ G).reshape(n, nsub, 4).mean(axis=1)  # τ_h that MuJoCo actually got
    np.testing.assert_allclose(log.tau_h, applied, atol=1e-9)
    sel = log.t >= 2.5
    want = 0.3 * np.mean([MyoArmGravity().torque_h(q) for q in log.q_h[sel]], axis=0)
    got = applied[sel].mean(axis=0)
    assert got[1] == pytest.approx(want[1], rel=0.15)  # shoulder_elv (others < 0.15 N m here)
    assert 0.4 * want[3] < got[3] < 1.2 * want[3]  # elbow: see the docstring

    assert np.abs(w.d.qfrc_applied).max() > 0.1  # the cuff forces of the last gravity step are still in the data
    spy.clear()
    none = run_trial("no_exo", w, trial.clip)
    assert len(spy.qfrc) == len(none.t) * nsub  # every physics step of the trial was seen
    assert max(np.abs(f).max() for f in spy.qfrc) == 0.0  # no force on the arm, from the first step to the last
    assert max(spy.xfrc) == 0.0
    assert np.abs(none.tau_h).max() == 0.0


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from atp_warp.studies.emg import main

    assert main(["--out", str(tmp_path), "--tasks", "task9"]) == 2
    assert "task9" in capsys.readouterr().err
    assert main(["--out", str(tmp_path), "--conditions", "magic"]) == 2
    assert main(["--out", str(tmp_path), "--config", str(tmp_path / "missing.yaml")]) == 2
    assert main(["--out", str(tmp_path), "--repetitions", "x"]) == 2
    capsys.readouterr()
    assert main(["--out", str(tmp_path), "--wearer-policy", str(tmp_path / "none.pt")]) == 2
    assert "wearer policy file not found" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written


def test_cuff_pose_stays_on_the_exo_branch():
    """Along a drift of the elevated arm where KinMap.forward switches between its two (J1, J2, J3) solutions,
    CuffPose moves continuously, reproduces the arm's orientation and gives the Jacobian of that branch."""
    from atp_warp.sim.exo.kinmap import default_kinmap
    from atp_warp.studies.wearer import CuffPose

    km = default_kinmap()
    a, b = np.array([1.49, 2.167, 0.23, 1.285]), np.array([0.84, 2.402, 0.503, 1.051])  # measured drift, no exo
    path = a + np.linspace(0, 1, 101)[:, None] * (b - a)
    fwd = np.array([km.forward(q) for q in path])
    assert np.abs(np.diff(fwd[:, :3], axis=0)).max() > 1.0  # the closed-form branch choice jumps here
    cuff = CuffPose(km, path[0])
    prev = cuff.q_m.copy()
    for q in path[1:]:
        qm = cuff.update(q)
        assert np.abs(qm - prev).max() < 0.1
        np.testing.assert_allclose(km.exo_rotation(qm), km.humerus_rotation(q), atol=1e-9)
        prev = qm
    eps = 1e-6
    J = cuff.jacobian(path[-1])
    base = cuff.q_m.copy()
    for k in range(4):
        e = np.zeros(4)
        e[k] = eps
        cuff.q_m = base.copy()
        qp = cuff.update(path[-1] + e)
        cuff.q_m = base.copy()
        qm_ = cuff.update(path[-1] - e)
        np.testing.assert_allclose((qp - qm_) / (2 * eps), J[:, k], atol=1e-5)


def test_study_levels_use_the_trial_window(monkeypatch):
    """run_study takes every per-trial number (EMG level, all-muscle level, tracking RMSE, delivered τ_h) over the
    trial's EMG window only: static trials over [static_settle_s, static_settle_s + static_hold_s], dynamic ones
    after dynamic_lead_s (configs/emg.yaml protocol; emg_tasks docstring), both ends included.

    The trials' logs are synthetic (run_trial replaced), built so that the windowed values are known by hand:
    every activation a(t) = t / 10 (so a window [t0, t1] of the 100 Hz grid has mean %MVC 100 (t0 + t1) / 20),
    a tracking error of 0.02 rad and τ_h = (1, 2, 3, 4) N m inside the window, 1 rad and 100 N m outside."""
    from atp_warp.studies import emg as study
    from atp_warp.studies import wearer as wearer_mod
    from atp_warp.studies.emg_tasks import make_trial, parse_protocol, parse_tasks
    from atp_warp.studies.wearer import TrialLog

    cfg = load_config("emg")
    p = cfg["protocol"]
    windows = {"task1": (float(p["static_settle_s"]), float(p["static_settle_s"]) + float(p["static_hold_s"]))}
    tasks = [t for t in parse_tasks(cfg, cfg["emg"]["groups"]) if t.key in ("task1", "task4")]
    proto = parse_protocol(cfg)
    trials = [make_trial(t, proto, 0, 0, 100.0) for t in tasks]
    windows["task4"] = (float(p["dynamic_lead_s"]), trials[1].clip.duration)
    tau_in = np.array([1.0, 2.0, 3.0, 4.0])

    imu_seeds = {}

    def fake_run_trial(condition, wearer, clip, assist=None, alpha=1.0, imu_seed=0):
        imu_seeds[(clip.name, condition)] = imu_seed
        n = clip.num_frames - 1
        t = np.arange(1, n + 1) / clip.fps  # sample k: the end of control period k (frame k + 1)
        t0, t1 = windows[clip.name.split("_")[1]]
        inside = ((t >= t0 - 1e-9) & (t <= t1 + 1e-9))[:, None]
        act = np.repeat((t / 10.0)[:, None], myoarm.NU, axis=1)
        q_ref = clip.qpos[1:n + 1].copy()
        return TrialLog(t, act, act.copy(), q_ref + np.where(inside, 0.02, 1.0), q_ref,
                        np.where(inside, tau_in, 100.0))

    monkeypatch.setattr(wearer_mod, "run_trial", fake_run_trial)
    rows, meta = study.run_study(cfg, tasks, ["no_exo", "atp"], trials, progress=False)
    assert len(rows) == 4
    # the simulated IMU's noise: one seed per trial, the same in both conditions (paired trials)
    per_trial = {c: {imu_seeds[(c, k)] for k in ("no_exo", "atp")} for c in {n for n, _ in imu_seeds}}
    assert all(len(s) == 1 for s in per_trial.values()) and len(set.union(*per_trial.values())) == 2
    assert meta["imu_noise_rad"] == 0.0 and meta["qd_window_s"] == 0.0
    for r in rows:
        t0, t1 = windows[r["task"]]
        assert r["window_s"] == pytest.approx([t0, t1])
        want = 100.0 * (t0 + t1) / 2 / 10.0
        assert r["levels_mvc_pct"] == pytest.approx(dict.fromkeys(("BB", "TB", "DELT"), want), rel=1e-9)
        assert r["all_muscles_mvc_pct"] == pytest.approx(want, rel=1e-9)
        assert r["rmse_rad"] == pytest.approx(0.02, rel=1e-9)
        assert r["assist_tau_h_nm"] == pytest.approx(tau_in.tolist(), rel=1e-12)
    # the window matters: the static and the dynamic task see different spans of the same a(t) = t / 10
    assert rows[0]["levels_mvc_pct"]["BB"] == pytest.approx(30.0) and rows[2]["levels_mvc_pct"]["BB"] > 35.0


def test_assistance_fraction_scales_with_body_weight_against_the_one_reference_arm():
    """α = 0.3 · M / 70 kg with the reference mass of configs/wearer.yaml (as the sweeps' assist_gain); the
    study's own copy of the reference mass is refused with one line."""
    from atp_warp.config import BadInput
    from atp_warp.studies.emg import assistance_fraction
    from atp_warp.sweep.wearer import model_constants

    assert model_constants()["ref_mass_kg"] == 70.0
    assert assistance_fraction({"assistance": {"fraction_at_reference": 0.3, "wearer_mass_kg": 84.0}}) == \
        pytest.approx(0.36)
    with pytest.raises(BadInput, match="wearer.yaml"):
        assistance_fraction({"assistance": {"reference_mass_kg": 80.0}})


def test_the_wearer_is_the_configs_fixed_policy_and_the_policy_under_study_is_the_source(monkeypatch, tmp_path):
    """run_study drives the simulated wearer with the config's ``wearer_policy`` (or the one given) and hands the
    policy under study to the pipeline only (Assistance.policy, the τ_h source): the study rates the torque
    source, not the human model. Checked by the weights each role holds; a missing wearer file is one BadInput."""
    from atp_warp.config import ROOT
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.studies import emg as study
    from atp_warp.studies import wearer as wearer_mod
    from atp_warp.studies.emg_tasks import make_trial, parse_protocol, parse_tasks
    from atp_warp.studies.wearer import TrialLog
    from atp_warp.tasks.policy_io import load_policy

    cfg = load_config("emg")
    assert study.wearer_policy(cfg) == ROOT / cfg["wearer_policy"] == ROOT / "assets" / "wearer" / "policy.pt"
    with pytest.raises(BadInput, match="wearer policy file not found"):
        study.wearer_policy(cfg, tmp_path / "none.pt")
    with pytest.raises(BadInput, match="wearer_policy"):
        study.wearer_policy({k: v for k, v in cfg.items() if k != "wearer_policy"})
    student = ROOT / "assets" / "init" / "dagger_energy_h20_seed2_policy.pt"
    first = {p: NumpyPolicy(load_policy(p)).layers[0][0] for p in (study.wearer_policy(cfg), student)}
    assert not np.array_equal(*first.values())  # two different controllers
    seen = []

    def fake_run_trial(condition, wearer, clip, assist=None, alpha=1.0, imu_seed=0):
        seen.append((wearer.tr.policy.layers[0][0], assist.policy.layers[0][0]))
        n = clip.num_frames - 1
        z = np.zeros((n, myoarm.NU))
        return TrialLog(np.arange(1, n + 1) / clip.fps, z, z, clip.qpos[1:n + 1], clip.qpos[1:n + 1], np.zeros((n, 4)))

    monkeypatch.setattr(wearer_mod, "run_trial", fake_run_trial)
    tasks = parse_tasks(cfg, cfg["emg"]["groups"])[:1]
    trials = [make_trial(tasks[0], parse_protocol(cfg), 0, 0, 100.0)]
    for source, wearer, want in ((student, None, study.wearer_policy(cfg)), (None, student, student)):
        seen.clear()
        study.run_study(cfg, tasks, ["no_exo", "atp"], trials, source, progress=False, wearer_policy_path=wearer)
        want_source = NumpyPolicy(load_policy(source)).layers[0][0]
        assert len(seen) == 2
        for w_weights, s_weights in seen:
            np.testing.assert_array_equal(w_weights, first[want])
            np.testing.assert_array_equal(s_weights, want_source)

