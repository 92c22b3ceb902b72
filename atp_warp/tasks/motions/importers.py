"""Importers: AMASS / SMPL(-H/-X) ``.npz``, BVH (LaFAN1-style, via ``bvhio``) and CSV → :class:`Clip`.

The skeleton importers build, per frame, the source arm's anatomical humerus basis in the thorax frame and its
forearm direction in that basis, and hand them to :func:`kinematics.arm_angles` (its module doc gives the
shoulder/elbow decomposition and the MyoArm conventions). Angles are then range-checked like any clip.

**AMASS / SMPL** (``poses`` [T, 3·J] axis-angle, J ≥ 22 body joints: SMPL 24, SMPL-H 52, SMPL-X 55;
``mocap_framerate`` or ``mocap_frame_rate``). SMPL axes: y up, x to the body's left, z forward, so a vector in
SMPL axes maps to the MyoArm thorax frame (x anterior, y up, z right) by M = [[0,0,1],[0,1,0],[−1,0,0]], and a
rotation R by M R Mᵀ. SMPL's local joint rotations act in world-aligned rest frames; joint 9 (spine3) is the
thorax, so the right humerus rotation relative to the thorax is R_14 (right_collar) · R_17 (right_shoulder) and
the elbow's is R_19 (right_elbow); the left arm uses 13/16/18 and is mirrored. Root, spine and neck rotations do
not enter. Rest pose: the SMPL T-pose, taken as the right arm straight along −x_smpl (= +z thorax: elevation
π/2 in the frontal plane) with the elbow hinge along +y_smpl (up; the right elbow flexes by a positive rotation
about +y at rest, the left one about −y), i.e. elv_angle ≈ 0, shoulder_elv ≈ π/2, shoulder_rot ≈ 0 (elbow crease
forward), elbow_flexion = 0; "≈" because MyoArm's shoulder axes are tilted a few degrees from the thorax axes.
The SMPL template's few degrees of arm droop are ignored.

**BVH** (read with :func:`bvhio.readAsBvh`; channel rotations are intrinsic in channel order). No assumption is
made on the world axes or on the all-zero pose (LaFAN1's is not a T-pose: its bones lie along each joint's +x);
everything comes from the skeleton offsets, which are fixed in their parent joint's frame. Thorax frame (in the
thorax joint's frame; thorax = deepest common ancestor of both arms, e.g. Spine2): right = offset of the first
joint of the right arm chain − that of the left one (RightShoulder − LeftShoulder), up = the neck offset
orthogonalised against it, anterior = up × right. Humerus basis (in the arm joint's frame): bone = offset of the
forearm joint, hinge = the elbow axis, estimated as Σ_t |u × f_t| (u × f_t) over frames (u the bone, f_t the
forearm direction: the hand offset turned by the forearm joint's rotation; needs a bend ≥ 10° somewhere) or
given as ``elbow_axis``. Then H_s = A_tᵀ · (local rotations from the thorax's child down to the arm joint) · A_h
and the forearm direction in the basis is A_hᵀ f_t.

**CSV**: a header line with ``time`` (s, strictly increasing) and/or the 4 joint names in any order (radians, or
degrees with a ``# units: deg`` comment line); without ``time`` the rate comes from a ``# fps: 100`` comment
line or the ``fps`` argument. Comment lines start with ``#``. Non-uniform time stamps are resampled (PCHIP) onto
a uniform grid at the median rate.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from atp_warp.config import BadInput
from atp_warp.sim.myoarm import INDEPENDENT
from atp_warp.tasks.motions import kinematics
from atp_warp.tasks.motions.clip import Clip, _read_npz, check_arrays, clip_from_arrays

SMPL_TO_THORAX = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
"""M: SMPL axes (x left, y up, z forward) → MyoArm thorax axes (x anterior, y up, z right)."""

SMPL_JOINTS = {"spine3": 9, "left_collar": 13, "right_collar": 14, "left_shoulder": 16, "right_shoulder": 17,
               "left_elbow": 18, "right_elbow": 19}
"""SMPL body joint indices used here (the first 22 joints are common to SMPL, SMPL-H and SMPL-X)."""

SMPL_REST_ARM = {"right": np.array([-1.0, 0.0, 0.0]), "left": np.array([1.0, 0.0, 0.0])}
"""Rest (T-pose) direction of each upper arm, shoulder → elbow, in SMPL axes."""

SUFFIXES = (".npz", ".bvh", ".csv")


def _side(side: str) -> str:
    if side not in ("right", "left"):
        raise BadInput(f"side must be 'right' or 'left', got {side!r}")
    return side


def _finish(where: str, qpos: np.ndarray, fps: float, source: str, name: str, clip_to_range: bool) -> Clip:
    fps, qpos, _ = check_arrays(where, fps, qpos, None, INDEPENDENT, clip_to_range)
    return Clip(fps, qpos, None, source=source, name=name)


# ---------------------------------------------------------------------------------------------- AMASS / SMPL
def _smpl_rest_basis(side: str) -> np.ndarray:
    """Anatomical humerus basis of the SMPL T-pose arm in the thorax frame (bone ∓z lateral, hinge ±y)."""
    s = 1.0 if side == "right" else -1.0
    return kinematics.anatomical_basis(SMPL_TO_THORAX @ SMPL_REST_ARM[side], [0.0, s, 0.0])


def _to_thorax(R: Rotation) -> Rotation:
    M = SMPL_TO_THORAX
    return Rotation.from_matrix(M @ R.as_matrix() @ M.T)


def smpl_arm_angles(poses: np.ndarray, side: str = "right") -> np.ndarray:
    """qpos [T, 4] of SMPL axis-angle ``poses`` [T, ≥66] (see module doc); angles are not range-checked."""
    side = _side(side)
    J = SMPL_JOINTS

    def rot(j: int) -> Rotation:
        return Rotation.from_rotvec(poses[:, 3 * j: 3 * j + 3])

    B0 = _smpl_rest_basis(side)
    Q = _to_thorax(rot(J[f"{side}_collar"]) * rot(J[f"{side}_shoulder"]))
    H_s = Q * Rotation.from_matrix(B0)
    f_s = _to_thorax(rot(J[f"{side}_elbow"])).apply(-B0[:, 1]) @ B0  # B0ᵀ F u_rest (straight rest arm)
    return kinematics.arm_angles(H_s, f_s, mirror=side == "left")


def smpl_poses_of(qpos: np.ndarray, twist: np.ndarray | None = None, collar: np.ndarray | None = None,
                  num_joints: int = 52) -> np.ndarray:
    """Forward construction (right arm): SMPL axis-angle poses [T, 3·num_joints] whose arm gives qpos [T, 4].

    collar [T, 3]: a right_collar rotation vector to include (the shoulder compensates it); twist [T]: forearm
    pronation in the elbow rotation. Other joints are zero. The inverse of :func:`smpl_arm_angles`.
    """
    qpos = np.atleast_2d(qpos)
    M, B0 = SMPL_TO_THORAX, Rotation.from_matrix(_smpl_rest_basis("right"))
    H_s, F_s = kinematics.arm_frames(qpos, twist)
    Q_s = Rotation.from_matrix(M.T @ (H_s * B0.inv()).as_matrix() @ M)
    F = Rotation.from_matrix(M.T @ (B0 * F_s * B0.inv()).as_matrix() @ M)
    C = Rotation.from_rotvec(np.zeros((len(qpos), 3)) if collar is None else collar)
    poses = np.zeros((len(qpos), 3 * num_joints))
    J = SMPL_JOINTS
    for j, R in ((J["right_collar"], C), (J["right_shoulder"], C.inv() * Q_s), (J["right_elbow"], F)):
        poses[:, 3 * j: 3 * j + 3] = R.as_rotvec()
    return poses


def amass_clip_from_arrays(path: Path, data: dict[str, np.ndarray], side: str = "right",
                           clip_to_range: bool = False, fps: float | None = None) -> Clip:
    poses = np.asarray(data["poses"])
    if poses.ndim != 2 or poses.shape[1] < 66 or poses.shape[1] % 3:
        raise BadInput(f"{path}: poses has shape {list(poses.shape)}, expected [T, 3*J] with J >= 22 SMPL joints")
    if fps is None:
        key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in data), None)
        if key is None:
            raise BadInput(f"{path}: no mocap_framerate (or mocap_frame_rate) key; pass fps")
        fps = float(np.asarray(data[key]).reshape(()))
    poses = poses.astype(float)
    bad = ~np.isfinite(poses)
    if bad.any():
        raise BadInput(f"{path}: frame {int(np.argmax(bad.any(1)))}: NaN/Inf in poses")
    qpos = smpl_arm_angles(poses, side)
    return _finish(str(path), qpos, fps, f"amass:{path}:{side}", path.stem, clip_to_range)


def load_amass(path: str | os.PathLike, side: str = "right", clip_to_range: bool = False,
               fps: float | None = None) -> Clip:
    """Clip of the right (or left) arm of an AMASS / SMPL-family ``.npz`` (``poses``, ``mocap_framerate``)."""
    p = Path(path)
    data = _read_npz(p)
    if "poses" not in data:
        raise BadInput(f"{p}: no 'poses' key (not an AMASS / SMPL motion file)")
    return amass_clip_from_arrays(p, data, side, clip_to_range, fps)


# ---------------------------------------------------------------------------------------------------- BVH
BVH_JOINTS = {"right": dict(arm="RightArm", forearm="RightForeArm", hand="RightHand", other_arm="LeftArm"),
              "left": dict(arm="LeftArm", forearm="LeftForeArm", hand="LeftHand", other_arm="RightArm")}
"""Default joint names (LaFAN1 / Mixamo style); each can be overridden by keyword."""

MIN_BEND_FOR_AXIS = np.deg2rad(10.0)
"""The elbow must bend at least this much somewhere in a BVH clip for its hinge axis to be estimated."""


def _read_text(path: Path, what: str) -> str:
    if not path.is_file():
        raise BadInput(f"{path}: motion file not found")
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise BadInput(f"{path}: not a readable {what} file ({type(e).__name__})") from None


def _bvh_precheck(path: Path) -> None:
    """Reject truncated files up front (bvhio's parser loops forever at an unexpected end of file)."""
    text = _read_text(path, "BVH")
    head, sep, motion = text.partition("MOTION")
    if not head.lstrip().startswith("HIERARCHY") or not sep or head.count("{") != head.count("}"):
        raise BadInput(f"{path}: not a BVH file (needs a complete HIERARCHY section followed by MOTION)")
    lines = [ln for ln in motion.splitlines() if ln.strip()]
    m = re.match(r"\s*Frames:\s*(\d+)\s*$", lines[0]) if lines else None
    if m is None or len(lines) < 2 or not lines[1].strip().startswith("Frame Time:"):
        raise BadInput(f"{path}: MOTION section needs 'Frames: N' and 'Frame Time: dt' lines")
    if len(lines) - 2 < int(m.group(1)):
        raise BadInput(f"{path}: declares {m.group(1)} frames but has {len(lines) - 2} frame lines")


def _bvh_tree(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)  # bvhio's "import glm" (PyGLM ≥ 2.8)
        import bvhio

    _bvh_precheck(path)
    try:
        bvh = bvhio.readAsBvh(str(path))
    except (SyntaxError, ValueError, IndexError) as e:
        raise BadInput(f"{path}: not a readable BVH file ({str(e).splitlines()[0] if str(e) else type(e).__name__})"
                       ) from None
    parent, joints = {}, {}

    def walk(j, par):
        joints[j.Name] = j
        parent[j.Name] = par
        for c in j.Children:
            walk(c, j.Name)

    walk(bvh.Root, None)
    return bvh, joints, parent


def _chain(parent: dict, name: str) -> list[str]:
    out = [name]
    while parent[out[-1]] is not None:
        out.append(parent[out[-1]])
    return out[::-1]  # root … name


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ValueError("zero-length vector")
    return v / n


def load_bvh(path: str | os.PathLike, side: str = "right", clip_to_range: bool = False,
             thorax: str | None = None, neck: str | None = None, elbow_axis=None, **names: str) -> Clip:
    """Clip of one arm of a BVH file (see module doc).

    names: arm / forearm / hand / other_arm joint names (defaults :data:`BVH_JOINTS`). thorax: the trunk joint
    both arms hang from (default: their deepest common ancestor); neck: the thorax child that points up (default:
    the one child of the thorax on neither arm's chain). elbow_axis: the elbow hinge in the arm joint's frame
    (default: estimated from the clip).
    """
    p = Path(path)
    side = _side(side)
    unknown_kw = set(names) - set(BVH_JOINTS[side])
    if unknown_kw:
        raise BadInput(f"load_bvh: unknown joint role(s) {sorted(unknown_kw)}")
    jn = {**BVH_JOINTS[side], **names}
    bvh, joints, parent = _bvh_tree(p)
    for role in ("arm", "forearm", "hand", "other_arm"):
        if jn[role] not in joints:
            raise BadInput(f"{p}: no joint {jn[role]!r} ({role}); joints are {', '.join(joints)}")
    arm_chain, other_chain = _chain(parent, jn["arm"]), _chain(parent, jn["other_arm"])
    if thorax is None:
        thorax = [a for a, b in zip(arm_chain, other_chain) if a == b][-1]
    if thorax not in arm_chain[:-1] or thorax not in other_chain[:-1]:
        raise BadInput(f"{p}: thorax joint {thorax!r} is not an ancestor of both {jn['arm']!r} and "
                       f"{jn['other_arm']!r}")
    if _chain(parent, jn["hand"])[-3:-1] != [jn["arm"], jn["forearm"]]:
        raise BadInput(f"{p}: expected the chain {jn['arm']} → {jn['forearm']} → {jn['hand']}")
    here, there = (arm_chain[arm_chain.index(thorax) + 1], other_chain[other_chain.index(thorax) + 1])
    if neck is None:
        rest = [c.Name for c in joints[thorax].Children if c.Name not in (here, there)]
        if len(rest) != 1:
            raise BadInput(f"{p}: cannot tell the neck among the children of {thorax!r}: {rest}; pass neck=")
        neck = rest[0]
    if neck not in joints or parent[neck] != thorax:
        raise BadInput(f"{p}: neck joint {neck!r} is not a child of {thorax!r}")
    T = int(bvh.FrameCount)
    frame_time = float(bvh.FrameTime)
    if T < 2:
        raise BadInput(f"{p}: BVH has {T} frame(s), need T >= 2")
    if not frame_time > 0:
        raise BadInput(f"{p}: Frame Time {frame_time} must be > 0")

    def off(name: str) -> np.ndarray:
        return np.array(joints[name].Offset, float)

    def local_rot(name: str) -> Rotation:
        keys = joints[name].Keyframes[:T]
        return Rotation.from_quat([[k.Rotation.x, k.Rotation.y, k.Rotation.z, k.Rotation.w] for k in keys])

    sign = 1.0 if side == "right" else -1.0
    try:
        right = _unit(sign * (off(here) - off(there)))
        bone, hand_dir = _unit(off(jn["forearm"])), _unit(off(jn["hand"]))
        up = _unit(off(neck) - (off(neck) @ right) * right)
    except ValueError:
        raise BadInput(f"{p}: zero-length bone or collinear neck/shoulders in the skeleton offsets") from None
    A_t = np.stack([np.cross(up, right), up, right], axis=1)  # anterior, up, right in the thorax joint frame
    R_chain = Rotation.identity(T)
    for n in arm_chain[arm_chain.index(thorax) + 1:]:
        R_chain = R_chain * local_rot(n)
    f_loc = local_rot(jn["forearm"]).apply(hand_dir)  # forearm direction in the arm joint's frame
    if elbow_axis is None:
        c = np.cross(bone, f_loc)
        s = np.linalg.norm(c, axis=1)
        if s.max() < np.sin(MIN_BEND_FOR_AXIS):
            raise BadInput(f"{p}: the elbow never bends {np.rad2deg(MIN_BEND_FOR_AXIS):.0f} deg, so its axis is "
                           f"unknown; pass elbow_axis (in the {jn['arm']} joint frame)")
        elbow_axis = (c * s[:, None]).sum(axis=0)
    try:
        A_h = kinematics.anatomical_basis(bone, elbow_axis)
    except ValueError:
        raise BadInput(f"{p}: elbow_axis {elbow_axis} is parallel to the upper arm") from None
    H_s = Rotation.from_matrix(A_t.T @ R_chain.as_matrix() @ A_h)
    qpos = kinematics.arm_angles(H_s, f_loc @ A_h, mirror=side == "left")
    fps = 1.0 / frame_time
    fps = float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps  # "Frame Time: 0.033333" → 30
    return _finish(str(p), qpos, fps, f"bvh:{p}:{side}", p.stem, clip_to_range)


# ---------------------------------------------------------------------------------------------------- CSV
_META = re.compile(r"^#\s*(fps|units)\s*[:=]\s*(\S+)\s*$", re.IGNORECASE)


def load_csv(path: str | os.PathLike, fps: float | None = None, clip_to_range: bool = False) -> Clip:
    """Clip of a CSV with a header of ``time`` and/or the 4 joint names (see module doc)."""
    p = Path(path)
    text = _read_text(p, "CSV")
    meta, header, rows = {}, None, []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            m = _META.match(s)
            if m:
                meta[m.group(1).lower()] = m.group(2).lower()
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            header = cells
            continue
        if len(cells) != len(header):
            raise BadInput(f"{p}: line {lineno}: {len(cells)} values, the header has {len(header)}")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            raise BadInput(f"{p}: line {lineno}: not a number in {s!r}") from None
    if header is None:
        raise BadInput(f"{p}: empty CSV (need a header with {', '.join(INDEPENDENT)} and time or fps)")
    unknown = [h for h in header if h not in INDEPENDENT and h != "time"]
    if unknown:
        raise BadInput(f"{p}: unknown column {unknown[0]!r} (allowed: time, {', '.join(INDEPENDENT)})")
    missing = [n for n in INDEPENDENT if n not in header]
    if missing or len(set(header)) != len(header):
        raise BadInput(f"{p}: header needs each of {', '.join(INDEPENDENT)} exactly once (missing {missing})")
    data = np.array(rows, float).reshape(len(rows), len(header))
    qpos = data[:, [header.index(n) for n in INDEPENDENT]]
    units = meta.get("units", "rad")
    if units not in ("rad", "deg"):
        raise BadInput(f"{p}: units must be rad or deg, got {units!r}")
    if units == "deg":
        qpos = np.deg2rad(qpos)
    if len(rows) < 2:
        raise BadInput(f"{p}: {len(rows)} data row(s), need T >= 2")
    if "time" in header:
        t = data[:, header.index("time")]
        dt = np.diff(t)
        if not (np.all(np.isfinite(t)) and np.all(dt > 0)):
            frame = int(np.argmax(~np.isfinite(t[1:]) | ~(dt > 0))) + 1
            raise BadInput(f"{p}: frame {frame}: time is not finite and strictly increasing")
        fps = 1.0 / float(np.median(dt))
        if np.abs(dt * fps - 1.0).max() > 1e-3 and np.all(np.isfinite(qpos)):
            n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
            qpos = PchipInterpolator(t - t[0], qpos, axis=0)(np.arange(n) / fps)
    elif "fps" in meta:
        try:
            fps = float(meta["fps"])
        except ValueError:
            raise BadInput(f"{p}: fps comment {meta['fps']!r} is not a number") from None
    if fps is None:
        raise BadInput(f"{p}: no time column, no '# fps: N' line and no fps given")
    return _finish(str(p), qpos, fps, f"csv:{p}", p.stem, clip_to_range)


def save_csv(clip: Clip, path: str | os.PathLike) -> None:
    """Write a clip as CSV (time + 4 joint columns, radians) atomically."""
    from atp_warp.config import atomic_write

    lines = [f"# fps: {clip.fps:g}", ",".join(("time",) + INDEPENDENT)]
    lines += [",".join(f"{v:.9g}" for v in (t, *q)) for t, q in zip(clip.times, clip.qpos)]
    atomic_write(path, "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------- dispatch
def load_motion_file(path: str | os.PathLike, clip_to_range: bool = False, side: str = "right") -> Clip:
    """Any supported file: a CONTRACTS clip ``.npz`` (has ``qpos``), an AMASS ``.npz`` (has ``poses``), ``.bvh``
    or ``.csv``."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        return load_bvh(p, side=side, clip_to_range=clip_to_range)
    if suffix == ".csv":
        return load_csv(p, clip_to_range=clip_to_range)
    if suffix != ".npz":
        raise BadInput(f"{p}: unsupported motion file type {suffix or '(none)'!r} (use .npz, .bvh or .csv)")
    data = _read_npz(p)
    if "qpos" in data:
        return clip_from_arrays(p, data, clip_to_range)
    if "poses" in data:
        return amass_clip_from_arrays(p, data, side, clip_to_range)
    raise BadInput(f"{p}: neither a motion clip (qpos) nor an AMASS file (poses); keys: {', '.join(data)}")
