"""Motion clips: format validation, velocities, resampling, p_r, importers (round trips), library, split, CLI."""

from __future__ import annotations

import zipfile

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from atp_warp.config import BadInput
from atp_warp.sim import myoarm
from atp_warp.tasks.motions import (Clip, derive_velocity, importers, kinematics, library, load_clip,
                                    resolve_motions, save_clip)
from atp_warp.tasks.motions.cli import main as cli_main
from atp_warp.tasks.motions.clip import resample

NAMES = myoarm.INDEPENDENT
RANGE = myoarm.info().range_h


def smooth_motion(T: int, fps: float, margin: float = 0.1, seed: int = 0) -> np.ndarray:
    """A smooth [T, 4] trajectory sweeping most of each joint range (kept ``margin`` inside it)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None] / fps
    lo, hi = RANGE[:, 0] + margin, RANGE[:, 1] - margin
    s = np.sin(2 * np.pi * rng.uniform(0.1, 0.4, 4) * t + rng.uniform(0, 2 * np.pi, 4))
    return (lo + hi) / 2 + (hi - lo) / 2 * s


def write_npz(path, **arrays):
    base = dict(fps=np.float64(50.0), joint_names=np.array(NAMES), qpos=smooth_motion(40, 50.0))
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})
    return path


# ------------------------------------------------------------------------------------------- format
def test_save_load_round_trip_and_atomic(tmp_path):
    q = smooth_motion(200, 60.0)
    clip = Clip(60.0, q, source="unit", name="x")
    save_clip(clip, tmp_path / "a.npz")
    back = load_clip(tmp_path / "a.npz")
    assert back.name == "a" and back.fps == 60.0 and back.source == "unit"
    np.testing.assert_array_equal(back.qpos, q)
    np.testing.assert_array_equal(back.qvel, clip.qvel)
    bad = Clip(60.0, np.where(np.arange(200)[:, None] == 5, 9.0, q))
    with pytest.raises(BadInput, match="frame 5"):
        save_clip(bad, tmp_path / "b.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]  # nothing half-written


def _nan_at_7():
    q = smooth_motion(40, 50.0)
    q[7, 2] = np.nan
    return q


def _out_at_12():
    q = smooth_motion(40, 50.0)
    q[12:, 1] = 3.3  # shoulder_elv above its 3.099 rad limit
    return q


@pytest.mark.parametrize("arrays, expect", [
    (dict(qpos=_nan_at_7()), r"frame 7: qpos\[shoulder_rot\] is nan"),
    (dict(qpos=np.where(np.arange(40)[:, None] == 3, np.inf, smooth_motion(40, 50.0))), "frame 3:.*inf"),
    (dict(qpos=smooth_motion(40, 50.0)[:, :3]), r"shape \[40, 3\], expected \[T, 4\]"),
    (dict(joint_names=np.array(["elv_angle", "shoulder_elv", "shoulder_rot", "elbow"])), "unknown joint name 'elbow'"),
    (dict(joint_names=np.array(NAMES[::-1])), "misordered"),
    (dict(fps=np.float64(5.0)), "fps = 5 is below the minimum 10"),
    (dict(qpos=smooth_motion(1, 50.0)), "T = 1 frame"),
    (dict(qpos=_out_at_12()), r"frame 12: shoulder_elv = 3.3000 rad is outside the MyoArm range \[0.0000, 3.0992\]"),
    (dict(qvel=np.zeros((39, 4))), "qvel has shape"),
    (dict(qpos=None), "missing key 'qpos'"),
])
def test_validation_errors_name_file_and_frame(tmp_path, arrays, expect):
    path = write_npz(tmp_path / "bad.npz", **arrays)
    with pytest.raises(BadInput, match=expect) as e:
        load_clip(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg


def test_unreadable_and_missing_files(tmp_path):
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(BadInput, match="junk.npz: not a readable .npz"):
        load_clip(tmp_path / "junk.npz")
    with pytest.raises(BadInput, match="not found"):
        load_clip(tmp_path / "none.npz")


def test_clip_to_range_clips_and_zeroes_velocity(tmp_path):
    path = write_npz(tmp_path / "out.npz", qpos=_out_at_12(), qvel=np.ones((40, 4)))
    clip = load_clip(path, clip_to_range=True)
    assert clip.qpos[12:, 1].max() == pytest.approx(RANGE[1, 1])
    assert np.all(clip.qvel[12:, 1] == 0.0) and np.all(clip.qvel[:12] == 1.0) and np.all(clip.qvel[:, 0] == 1.0)


# ------------------------------------------------------------------------------- velocity / resample / p_r
def test_velocity_matches_analytic_derivative_of_sinusoid():
    fps, f, A = 100.0, 0.7, 0.8
    t = np.arange(500) / fps
    q = 1.0 + A * np.sin(2 * np.pi * f * t)[:, None] * np.ones(4)
    v = derive_velocity(q, fps)
    exact = A * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    assert np.abs(v[:, 0] - exact).max() < 2e-3  # edges (one-sided fits) included; peak speed is 3.5 rad/s
    assert np.abs(v[5:-5, 0] - exact[5:-5]).max() < 1e-4
    noisy = q + np.random.default_rng(0).normal(0, 1e-3, q.shape)  # 1 mrad sample noise

    def rms(e):
        return float(np.sqrt(np.mean(e ** 2)))

    smoothed = rms(derive_velocity(noisy, fps)[10:-10, 0] - exact[10:-10])
    raw = rms(np.gradient(noisy[:, 0], 1 / fps) - exact)  # ≈ σ · fps / √2 = 0.07 rad/s
    assert smoothed < 0.035 and smoothed < raw / 2.5
    short = derive_velocity(q[:3], fps)  # too short for a window: finite differences
    np.testing.assert_allclose(short[1, 0], (q[2, 0] - q[0, 0]) * fps / 2)


def test_resample_to_control_rate():
    fps, f = 120.0, 0.4
    t = np.arange(361) / fps  # 3 s
    q = 1.2 + 0.5 * np.sin(2 * np.pi * f * t)[:, None] * np.ones(4)
    qd = 0.5 * 2 * np.pi * f * np.cos(2 * np.pi * f * t)[:, None] * np.ones(4)
    r = resample(Clip(fps, q, qd, name="s"), 100.0)
    assert r.fps == 100.0 and r.num_frames == 301 and r.duration == pytest.approx(3.0)
    tn = r.times
    np.testing.assert_allclose(r.qpos[:, 0], 1.2 + 0.5 * np.sin(2 * np.pi * f * tn), atol=1e-5)
    np.testing.assert_allclose(r.qvel[:, 0], 0.5 * 2 * np.pi * f * np.cos(2 * np.pi * f * tn), atol=1e-4)
    step = np.zeros((50, 4)) + 0.5
    step[25:, 3] = RANGE[3, 1]  # a hold at the upper limit: PCHIP must not overshoot it
    up = resample(Clip(10.0, step), 97.0)
    assert up.qpos[:, 3].max() <= RANGE[3, 1] and up.qpos[:, 3].min() >= 0.5
    with pytest.raises(BadInput, match="below the minimum"):
        resample(r, 5.0)


def test_reference_pose_through_coupling():
    q = smooth_motion(30, 50.0)
    clip = Clip(50.0, q)
    p_r, pd_r = clip.reference()
    names = [n.removesuffix("_r") for n in myoarm.info().joint_names]
    assert p_r.shape == pd_r.shape == (30, 15)
    np.testing.assert_allclose(p_r[:, myoarm.info().independent_idx], q)
    np.testing.assert_allclose(p_r[:, names.index("shoulder1_r2")], -q[:, 0])  # coupled as −elv_angle
    np.testing.assert_allclose(p_r[:, names.index("sternoclavicular_r2")], -0.242 * q[:, 1], rtol=1e-3)
    np.testing.assert_allclose(pd_r, clip.qvel @ myoarm.info().G.T)


# -------------------------------------------------------------------------------------------- kinematics
def test_shoulder_convention_matches_mujoco_model():
    m = myoarm.build_model()
    d = mujoco.MjData(m)
    root, hum, ulna = (m.body(n).id for n in ("myoarm_r_root", "humerus_r", "ulna_r"))
    q = smooth_motion(400, 20.0)[::20]
    for qi in q:
        d.qpos[:] = myoarm.info().G @ qi
        mujoco.mj_kinematics(m, d)
        R = d.xmat[root].reshape(3, 3).T @ d.xmat[hum].reshape(3, 3)
        E = kinematics.humerus_rotation(*qi[:3])[0].as_matrix()
        assert Rotation.from_matrix(R.T @ E).magnitude() < 1e-4
        f = d.xmat[hum].reshape(3, 3).T @ d.xmat[ulna].reshape(3, 3) @ -kinematics.model_axes().a
        f_s = f @ kinematics.myoarm_basis()
        assert abs(np.arctan2(f_s[0], -f_s[1]) - qi[3]) < 0.01  # oblique elbow axis: ≤ 7 mrad
        ideal = kinematics.humerus_rotation(*qi[:3], axes=kinematics.IDEAL_AXES)[0]  # OpenSim's Y–X–Y, ideal axes
        yxy = Rotation.from_euler("YXY", [qi[0], -qi[1], qi[2] - qi[0]])
        assert (ideal.inv() * yxy).magnitude() < 1e-12 and (ideal.inv() * Rotation.from_matrix(E)).magnitude() < 0.15


def test_shoulder_angles_at_singularity_keep_axial_rotation():
    q = np.array([[0.7, 0.3, 0.4, 0.5], [0.7, 0.0, 0.4, 0.5], [0.9, 0.3, 0.6, 0.5]])
    H, F = kinematics.arm_frames(q)
    back = kinematics.arm_angles(H, F.apply([0.0, -1.0, 0.0]))
    assert back[1, 1] == pytest.approx(0.0, abs=1e-9) and back[1, 0] == pytest.approx(0.8)  # φ interpolated
    assert back[1, 2] == pytest.approx(0.4, abs=1e-9)  # at θ = 0, E = R_a(ρ): the axial rotation stays defined
    np.testing.assert_allclose(back[[0, 2]], q[[0, 2]], atol=1e-9)
    wrap = np.array([[-1.5, 1.0, 2.0, 0.5]])  # ψ = ρ − φ = 3.5 wraps past π: ρ must come back on its 2π branch
    H, F = kinematics.arm_frames(wrap)
    np.testing.assert_allclose(kinematics.arm_angles(H, F.apply([0.0, -1.0, 0.0])), wrap, atol=1e-9)


# ------------------------------------------------------------------------------------------ AMASS / SMPL
def test_amass_round_trip_right_and_left(tmp_path):
    fps, T = 60.0, 300
    q = smooth_motion(T, fps, seed=3)
    rng = np.random.default_rng(1)
    t = np.arange(T)[:, None] / fps
    poses = importers.smpl_poses_of(q, twist=0.6 * np.sin(t[:, 0]), collar=0.25 * np.sin(t * [1.0, 1.7, 2.3]))
    other = [j for j in range(52) if j not in (14, 17, 19)]
    poses[:, np.ravel([[3 * j, 3 * j + 1, 3 * j + 2] for j in other])] = rng.normal(0, 0.3, (T, 3 * len(other)))
    np.savez(tmp_path / "walk_poses.npz", poses=poses, mocap_framerate=np.float64(fps), betas=np.zeros(16),
             trans=np.zeros((T, 3)), gender="neutral")
    clip = resolve_motions(tmp_path / "walk_poses.npz")[0]
    assert clip.fps == fps and clip.name == "walk_poses"
    assert np.abs(clip.qpos - q).max() < 1e-3
    mirrored = np.zeros_like(poses)  # the right arm's rotations mirrored into the left-arm slots
    for r, l in ((14, 13), (17, 16), (19, 18)):
        mirrored[:, 3 * l: 3 * l + 3] = poses[:, 3 * r: 3 * r + 3] * [1.0, -1.0, -1.0]
    np.savez(tmp_path / "left.npz", poses=mirrored, mocap_frame_rate=np.float64(fps))
    assert np.abs(importers.load_amass(tmp_path / "left.npz", side="left").qpos - q).max() < 1e-3


def test_smpl_conventions_by_hand():
    index = dict(left_collar=13, right_collar=14, left_shoulder=16, right_shoulder=17, left_elbow=18,
                 right_elbow=19)  # SMPL's kinematic tree, written out independently of the importer

    def angles(**rotvecs):
        poses = np.zeros((1, 72))
        for j, r in rotvecs.items():
            poses[0, 3 * index[j]: 3 * index[j] + 3] = r
        return importers.smpl_arm_angles(poses)[0]

    tilt = 0.06  # MyoArm's shoulder axes are a few degrees off the thorax axes
    rest = angles()
    assert rest[1] == pytest.approx(np.pi / 2, abs=tilt) and abs(rest[0]) < tilt and rest[3] == 0.0
    down = angles(right_shoulder=[0, 0, np.pi / 2])  # T-pose arm swung down about SMPL z (forward)
    assert down[1] < tilt and abs(down[2]) < tilt
    fwd = angles(right_shoulder=[0, np.pi / 2, 0])  # swung forward about SMPL y (up): sagittal plane
    assert fwd[0] == pytest.approx(np.pi / 2, abs=tilt) and fwd[1] == pytest.approx(np.pi / 2, abs=tilt)
    both = angles(right_collar=[0, 0, np.pi / 4], right_shoulder=[0, 0, np.pi / 4])  # collar + shoulder compose
    np.testing.assert_allclose(both, down, atol=1e-9)
    elbow = angles(right_elbow=[0, np.pi / 2, 0])  # right elbow flexes about +y at rest
    assert elbow[3] == pytest.approx(np.pi / 2, abs=1e-9)
    assert angles(left_elbow=[0, 1.0, 0], left_shoulder=[0, 0, 1.0])[3] == 0.0  # left joints are not read


def test_amass_errors(tmp_path):
    np.savez(tmp_path / "a.npz", poses=np.zeros((10, 30)), mocap_framerate=30.0)
    with pytest.raises(BadInput, match=r"a.npz: poses has shape \[10, 30\]"):
        importers.load_amass(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", poses=np.zeros((10, 156)))
    with pytest.raises(BadInput, match="mocap_framerate"):
        resolve_motions(tmp_path / "b.npz")


# --------------------------------------------------------------------------------------------------- BVH
LAFAN = dict(  # LaFAN1-like: every bone along its joint's local +x, so the all-zero pose is not a T-pose
    offsets={"Hips": (0, 0, 0), "Spine": (6.9, -2.6, 0), "Spine1": (12.6, 0, 0), "Spine2": (12.3, 0, 0),
             "Neck": (25.8, 0, 0), "LeftShoulder": (19.7, -1.5, 6), "LeftArm": (11.3, 0, 0),
             "LeftForeArm": (28, 0, 0), "LeftHand": (25, 0, 0), "RightShoulder": (19.7, -1.5, -6),
             "RightArm": (11.3, 0, 0), "RightForeArm": (28, 0, 0), "RightHand": (25, 0, 0)},
    parents={"Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Neck": "Spine2", "LeftShoulder": "Spine2",
             "LeftArm": "LeftShoulder", "LeftForeArm": "LeftArm", "LeftHand": "LeftForeArm",
             "RightShoulder": "Spine2", "RightArm": "RightShoulder", "RightForeArm": "RightArm",
             "RightHand": "RightForeArm"},
    thorax="Spine2", up=(1, 0, 0), right=(0, 0, -1), arm="RightArm", forearm="RightForeArm",
    bone=(1, 0, 0), hinge=(0, 0.6, 0.8), names={})
TPOSE = dict(  # world-aligned T-pose facing +z, other joint names, arms straight off the chest
    offsets={"Root": (0, 90, 0), "Chest": (0, 20, 0), "Head": (0, 25, 0), "LUp": (15, 18, 0), "LLow": (28, 0, 0),
             "LWrist": (25, 0, 0), "RUp": (-15, 18, 0), "RLow": (-28, 0, 0), "RWrist": (-25, 0, 0)},
    parents={"Chest": "Root", "Head": "Chest", "LUp": "Chest", "LLow": "LUp", "LWrist": "LLow", "RUp": "Chest",
             "RLow": "RUp", "RWrist": "RLow"},
    thorax="Chest", up=(0, 1, 0), right=(-1, 0, 0), arm="RUp", forearm="RLow", bone=(-1, 0, 0), hinge=(0, 1, 0),
    names=dict(arm="RUp", forearm="RLow", hand="RWrist", other_arm="LUp"))


def write_bvh(path, sk: dict, qpos: np.ndarray, fps: float, seed: int = 0) -> None:
    """Forward construction: local rotations that give qpos through the documented thorax/humerus bases."""
    T = len(qpos)
    rng = np.random.default_rng(seed)
    frames = np.arange(T)[:, None]
    rots = {n: Rotation.from_rotvec(0.4 * np.sin(frames / rng.uniform(8, 20, 3) + rng.uniform(0, 6, 3)))
            for n in sk["offsets"]}
    up, right = np.array(sk["up"], float), np.array(sk["right"], float)
    A_t = np.stack([np.cross(up, right), up, right], axis=1)
    A_h = kinematics.anatomical_basis(sk["bone"], sk["hinge"])
    H_s, F_s = kinematics.arm_frames(qpos, twist=0.5 * np.sin(frames[:, 0] / 7))
    chain, n = [], sk["parents"][sk["arm"]]
    while n != sk["thorax"]:
        chain.insert(0, n)
        n = sk["parents"][n]
    between = Rotation.identity(T)
    for n in chain:
        between = between * rots[n]
    rots[sk["arm"]] = between.inv() * Rotation.from_matrix(A_t @ H_s.as_matrix() @ A_h.T)
    rots[sk["forearm"]] = Rotation.from_matrix(A_h) * F_s * Rotation.from_matrix(A_h.T)
    path.write_text(bvh_text(sk, rots, fps))


def bvh_text(sk: dict, rots: dict, fps: float) -> str:
    """BVH file text of a skeleton with local rotations rots[name] ([T] Rotations), channels Z Y X."""
    T = len(next(iter(rots.values())))
    kids: dict = {}
    for c, p in sk["parents"].items():
        kids.setdefault(p, []).append(c)
    order, lines = [], ["HIERARCHY"]

    def emit(n, depth):
        order.append(n)
        ind, o = "  " * depth, sk["offsets"][n]
        lines.extend([f"{ind}{'JOINT' if depth else 'ROOT'} {n}", f"{ind}{{", f"{ind}  OFFSET {o[0]} {o[1]} {o[2]}",
                      f"{ind}  CHANNELS {3 if depth else 6}{'' if depth else ' Xposition Yposition Zposition'}"
                      f" Zrotation Yrotation Xrotation"])
        for c in kids.get(n, []):
            emit(c, depth + 1)
        if n not in kids:
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET 0 1 0", f"{ind}  }}"])
        lines.append(f"{ind}}}")

    root = next(n for n in sk["offsets"] if n not in sk["parents"])
    emit(root, 0)
    eul = {n: rots[n].as_euler("ZYX", degrees=True) for n in order}
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1 / fps:.6f}"]
    lines += [" ".join(f"{v:.8f}" for v in [1.0, 2.0, 3.0, *np.concatenate([eul[n][t] for n in order])])
              for t in range(T)]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("sk", [LAFAN, TPOSE], ids=["lafan", "tpose"])
def test_bvh_round_trip(tmp_path, sk):
    q = smooth_motion(150, 30.0, seed=5)
    write_bvh(tmp_path / "take.bvh", sk, q, 30.0)
    clip = importers.load_bvh(tmp_path / "take.bvh", **sk["names"])
    assert clip.fps == 30.0 and clip.num_frames == 150
    assert np.abs(clip.qpos - q).max() < 1e-3


@pytest.mark.filterwarnings("ignore:Gimbal lock")
def test_bvh_conventions_by_hand(tmp_path):
    T = 3
    rots = {n: Rotation.identity(T) for n in TPOSE["offsets"]}
    rots["RUp"] = Rotation.from_rotvec([[0, 0, 0], [0, 0, np.pi / 2], [0, np.pi / 2, 0]])  # T-pose, down, forward
    rots["RLow"] = Rotation.from_rotvec([[0, 1.0, 0], [0, 0, 0], [0, 0, 0]])  # elbow flexed 1 rad about +y
    (tmp_path / "h.bvh").write_text(bvh_text(TPOSE, rots, 30.0))
    q = importers.load_bvh(tmp_path / "h.bvh", elbow_axis=(0, 1, 0), **TPOSE["names"]).qpos
    tilt = 0.06  # MyoArm's shoulder axes are a few degrees off the thorax axes
    assert q[0, 1] == pytest.approx(np.pi / 2, abs=tilt) and abs(q[0, 0]) < tilt and abs(q[0, 2]) < tilt
    assert q[0, 3] == pytest.approx(1.0, abs=1e-6) and abs(q[1, 3]) < 1e-6
    assert q[1, 1] < tilt
    assert q[2, 0] == pytest.approx(np.pi / 2, abs=tilt) and q[2, 1] == pytest.approx(np.pi / 2, abs=tilt)


def test_bvh_errors(tmp_path):
    q = smooth_motion(20, 30.0)
    write_bvh(tmp_path / "t.bvh", LAFAN, q, 30.0)
    text = (tmp_path / "t.bvh").read_text().splitlines()
    (tmp_path / "cut.bvh").write_text("\n".join(text[:-5]) + "\n")  # bvhio would loop forever on this
    with pytest.raises(BadInput, match="declares 20 frames but has 15"):
        importers.load_bvh(tmp_path / "cut.bvh")
    with pytest.raises(BadInput, match="no joint 'RightElbow'"):
        importers.load_bvh(tmp_path / "t.bvh", forearm="RightElbow")
    still = q.copy()
    still[:, 3] = 0.05  # the elbow never bends: its axis cannot be estimated
    write_bvh(tmp_path / "s.bvh", LAFAN, still, 30.0)
    with pytest.raises(BadInput, match="never bends"):
        importers.load_bvh(tmp_path / "s.bvh")
    got = importers.load_bvh(tmp_path / "s.bvh", elbow_axis=LAFAN["hinge"])
    assert np.abs(got.qpos - still).max() < 1e-3


# --------------------------------------------------------------------------------------------------- CSV
def test_csv_formats(tmp_path):
    q = smooth_motion(100, 50.0)
    clip = Clip(50.0, q, name="c")
    importers.save_csv(clip, tmp_path / "c.csv")
    back = resolve_motions(tmp_path / "c.csv")[0]
    assert back.fps == pytest.approx(50.0) and np.abs(back.qpos - q).max() < 1e-6
    cols = [3, 1, 0, 2]  # any column order, degrees, rate from a comment line
    rows = "\n".join(",".join(f"{np.rad2deg(v):.9f}" for v in r[cols]) for r in q)
    (tmp_path / "d.csv").write_text("# fps: 50\n# units: deg\n" + ",".join(NAMES[c] for c in cols) + "\n" + rows)
    assert np.abs(importers.load_csv(tmp_path / "d.csv").qpos - q).max() < 1e-6
    t = np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.015, 0.025, 99)])  # jittered stamps
    lines = "\n".join(",".join(f"{v:.9f}" for v in (ti, 0.5, 1.0 + 0.2 * np.sin(ti), 0.3, 0.4)) for ti in t)
    (tmp_path / "j.csv").write_text("time," + ",".join(NAMES) + "\n" + lines)
    j = importers.load_csv(tmp_path / "j.csv")
    np.testing.assert_allclose(np.diff(j.times), 1 / j.fps)
    np.testing.assert_allclose(j.qpos[:, 1], 1.0 + 0.2 * np.sin(j.times), atol=1e-4)
    (tmp_path / "e.csv").write_text("time,elv_angle,shoulder_elv\n0,0,0\n")
    with pytest.raises(BadInput, match="e.csv: header needs each of"):
        importers.load_csv(tmp_path / "e.csv")
    (tmp_path / "f.csv").write_text(",".join(NAMES) + "\n" + rows)
    with pytest.raises(BadInput, match="no time column"):
        importers.load_csv(tmp_path / "f.csv")


# ------------------------------------------------------------------------------------------- resolution
def test_resolve_files_folders_and_names(tmp_path):
    folder = tmp_path / "clips"
    save_clip(Clip(50.0, smooth_motion(60, 50.0)), folder / "b.npz")
    importers.save_csv(Clip(50.0, smooth_motion(80, 50.0)), folder / "a.csv")
    np.savez(folder / "shape.npz", betas=np.zeros(10))  # AMASS subject file: skipped
    (folder / "notes.txt").write_text("ignored")
    clips = resolve_motions(folder, fps=100.0)
    assert [c.name for c in clips] == ["a", "b"] and all(c.fps == 100.0 for c in clips)
    assert clips[1].num_frames == 119
    assert len(resolve_motions([folder / "b.npz", "synthetic/shake"])) == 4
    assert [c.name for c in resolve_motions("synthetic/elbow_flexion")] == library.clip_names("elbow_flexion")
    assert resolve_motions("synthetic/reach_02", fps=50.0)[0].fps == 50.0
    for bad in ("synthetic/nope", "walking", tmp_path / "empty"):
        (tmp_path / "empty").mkdir(exist_ok=True)
        with pytest.raises(BadInput):
            resolve_motions(bad)


# ------------------------------------------------------------------------------------------------ library
def test_library_size_ranges_velocities():
    clips = library.synthetic()
    total = sum(c.duration for c in clips)
    assert len(clips) >= 30 and total >= 20 * 60
    assert {library.family_of(c.name) for c in clips} == set(library.FAMILIES)
    assert max(c.duration for c in clips if c.name.startswith("free_motion")) >= 240.0
    for c in clips:
        assert c.fps == library.DEFAULT_FPS and c.qpos.shape == c.qvel.shape
        margin = np.minimum(c.qpos - RANGE[:, 0], RANGE[:, 1] - c.qpos).min()
        assert margin >= library.MARGIN - 1e-9, c.name
        assert np.abs(c.qvel).max() <= library.FAMILIES[library.family_of(c.name)].v_max, c.name
        num = np.gradient(c.qpos, 1 / c.fps, axis=0)  # qvel is the true derivative of qpos
        assert np.abs(num - c.qvel)[1:-1].max() < 0.05, c.name


def test_library_smooth_c2_and_deterministic():
    for fam in library.FAMILIES:
        if fam == "free_motion":
            continue  # closed-form sum of sines: C-infinity
        c = library.synthetic_clip(f"{fam}_00", fps=1000.0)
        acc = np.diff(c.qvel, axis=0) * 1000.0
        jump = np.abs(np.diff(acc, axis=0)).max()  # per-ms change of acceleration: jerk · 1 ms
        assert jump < (8.0 if fam == "shake" else 0.5), (fam, jump)
    assert library.synthetic_clip("reach_00").num_frames == 4800
    assert round(float(library.synthetic_clip("reach_00").qpos.sum()), 6) == 13644.240382
    a, b = library.synthetic_clip("circles_01", 50.0), library.synthetic_clip("circles_01", 50.0)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    a.qpos[:] = 0  # callers get copies, the cache stays intact
    assert library.synthetic_clip("circles_01", 50.0).qpos.any()


def test_split_is_deterministic_balanced_and_disjoint():
    names = library.clip_names()
    train, held = library.split_names(names)
    assert set(train) | set(held) == set(names) and not set(train) & set(held)
    for fam in library.FAMILIES:
        assert any(n.startswith(fam) for n in held) and any(n.startswith(fam) for n in train)
    assert library.split_names(names[::-1]) == (train[::-1], held[::-1])
    assert library.split_names(names, seed=1) != (train, held)
    assert library.split_names(names, 0.0) == (names, [])
    h = [c.name for c in resolve_motions("synthetic:heldout")]
    assert h == held and [c.name for c in resolve_motions("synthetic:train")] == train


def test_extra_clips_are_new_draws_outside_the_library_and_join_with_plus(tmp_path):
    extra = resolve_motions("extra/free_motion/3", fps=50.0)
    assert extra[0].source.startswith("extra:extra_free_motion_00 seed=")
    assert [c.name for c in extra] == ["extra_free_motion_00", "extra_free_motion_01", "extra_free_motion_02"]
    lib = library.synthetic("synthetic/free_motion", fps=50.0)
    # the family's generator at index count + i: 4-min clips like free_motion_01..03, inside the free box
    assert all(c.fps == 50.0 and c.duration == pytest.approx(library.FREE_OTHER_S) for c in extra)
    box = library.FREE_BOX
    for c in extra:
        assert (c.qpos >= box[:, 0] - 1e-9).all() and (c.qpos <= box[:, 1] + 1e-9).all()
        assert np.abs(c.qvel).max() <= library.V_MAX
        assert min(np.abs(c.qpos[:len(o.qpos)] - o.qpos[:len(c.qpos)]).max() for o in lib) > 0.1  # new draws
    assert np.abs(extra[0].qpos - extra[1].qpos).max() > 0.1
    np.testing.assert_array_equal(resolve_motions("extra/free_motion/1", fps=50.0)[0].qpos, extra[0].qpos)
    # + joins specs; the library's split is untouched by extras
    both = resolve_motions("synthetic:train+extra/free_motion/2")
    train = [c.name for c in resolve_motions("synthetic:train")]
    assert [c.name for c in both] == train + ["extra_free_motion_00", "extra_free_motion_01"]
    assert [c.name for c in resolve_motions("synthetic:heldout")] == [
        "arm_raise_00", "lateral_raise_01", "elbow_flexion_02", "reach_01", "circles_02", "compound_00",
        "static_hold_01", "shake_00", "free_motion_00"]  # the held-out set every result is measured on
    plus = tmp_path / "a+b"  # an existing path with a '+' is a path, with or without a split suffix
    save_clip(Clip(50.0, smooth_motion(60, 50.0)), plus / "c.npz")
    assert [c.name for c in resolve_motions(plus)] == ["c"] and len(resolve_motions(f"{plus}:train")) == 1
    with pytest.raises(BadInput, match="synthetic:train\\+walking"):  # the error names the whole list
        resolve_motions("synthetic:train+walking")
    assert len(resolve_motions("extra/reach/2")) == 2
    for bad in ("extra/free_motion/0", "extra/free_motion/101", "extra/nope/3", "extra/free_motion",
                "synthetic:train+walking", "extra/free_motion/8:heldout", "synthetic:train+extra/reach/2:train"):
        with pytest.raises(BadInput):
            resolve_motions(bad)


# ---------------------------------------------------------------------------------------------------- CLI
def test_cli(tmp_path, capsys):
    assert cli_main(["list"]) == 0
    out = capsys.readouterr().out
    assert f"{len(library.clip_names())} clips" in out and "free_motion_00" in out
    assert cli_main(["list", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err
    bad = write_npz(tmp_path / "bad.npz", qpos=_out_at_12())
    assert cli_main(["validate", str(bad)]) == 2
    assert "bad.npz: frame 12" in capsys.readouterr().err
    assert cli_main(["validate", "--clip-to-range", str(bad)]) == 0
    np.savez(tmp_path / "m.npz", poses=importers.smpl_poses_of(smooth_motion(30, 30.0), num_joints=24),
             mocap_framerate=30.0)
    assert cli_main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "m_clip.npz"), "--fps", "100"]) == 0
    assert load_clip(tmp_path / "m_clip.npz").fps == 100.0
    assert cli_main(["export", "synthetic/shake", str(tmp_path / "lib")]) == 0
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == [f"shake_0{i}.npz" for i in range(3)]
    assert cli_main(["list", "--fps", "5"]) == 2
    with pytest.raises(SystemExit) as e:
        cli_main(["--help"])
    assert e.value.code == 0
    assert zipfile.is_zipfile(tmp_path / "lib" / "shake_00.npz")


def test_cli_process_exit_code_and_one_stderr_line(tmp_path):
    import subprocess
    import sys

    bad = write_npz(tmp_path / "bad.npz", qpos=_nan_at_7())
    r = subprocess.run([sys.executable, "-m", "atp_warp.tasks.motions", "validate", str(bad)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "bad.npz: frame 7" in r.stderr  # MyoArm's build warnings kept out
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
