"""Arm kinematics shared by the importers: humerus/forearm rotations ↔ MyoArm's four coordinates.

Thorax frame = the frame of MyoArm's body ``myoarm_r_root`` (OpenSim thorax axes): x anterior, y up, z right
(lateral for the right arm). MyoArm's shoulder is OpenSim's "plane of elevation" chain; its scapula joints are
undone by the ``unrot*`` joints, so the humerus orientation relative to the thorax is exactly

    E(φ, θ, ρ) = R_a(φ) · R_b(θ) · R_a(ρ − φ)                                                 (shoulder)

with a ≈ +y the axis of ``elv_angle`` (= of ``shoulder1_r2``, coupled as −φ, and of ``shoulder_rot``) and b ≈ −x
the axis of ``shoulder_elv``, both read from the MuJoCo model (:func:`model_axes`; b is orthogonalised against a,
a change of ~1e-5 rad). φ = ``elv_angle`` is the plane of elevation (0 frontal plane / abduction, π/2 sagittal
plane / flexion), θ = ``shoulder_elv`` the elevation (the arm swings laterally at φ = 0) and ρ = ``shoulder_rot``
the axial rotation (positive = internal). With the ideal axes this is the Y–X–Y sequence Ry(φ) Rx(−θ) Ry(ρ − φ).
The humerus long axis (shoulder → elbow) is −a in the humerus frame; the elbow flexes about the model's axis e
(≈ +z of the humerus frame), so flexion moves the forearm anteriorly from the straight arm (−a).

Inverse (:func:`shoulder_angles`): v = E·a depends on (φ, θ) only, a·v = cos θ, and the part of v normal to a is
sin θ · R_a(φ)(b × a); so θ = atan2(|v − (a·v)a|, a·v) ∈ [0, π] and φ is the signed angle about a from b × a to
that part. Then (R_a(φ)R_b(θ))ᵀE = R_a(ψ) and ρ = ψ + φ. At θ ≈ 0 or π the plane φ is undefined (only ρ is):
such frames take φ interpolated from the nearest defined frames, and ρ is computed with that φ, so the humerus
orientation is still reproduced exactly. φ and ρ are unwrapped over time (they assume a continuous motion) and
shifted by the multiple of 2π that puts most frames inside the MyoArm ranges.

Source skeletons (importers) give, per frame, an anatomical humerus basis H_s in the thorax frame (columns:
x anterior, y proximal along the bone, z the elbow hinge, lateral for a right arm; :func:`anatomical_basis`) and
the forearm direction f_s (elbow → wrist) in that basis. MyoArm's own basis is B_m (:func:`myoarm_basis`: bone −a,
hinge e orthogonalised against a), so the humerus orientation is E = H_s B_mᵀ (:func:`arm_angles`), and
``elbow_flexion`` = atan2(f_x, −f_y), the forearm's angle in the flexion plane (a twist of the forearm about its
own axis — pronation/supination — drops out; straight arm = 0). MyoArm's elbow axis e is 4.5° oblique to the
humerus (its carrying angle), so for the model's own forearm directions this angle differs from the joint angle
by at most 7 mrad over the elbow range. A left arm is mirrored onto the right one through the thorax's sagittal
plane: H → S H S, f → S f with S = diag(1, 1, −1).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.spatial.transform import Rotation

MIRROR = np.diag([1.0, 1.0, -1.0])
"""Reflection through the thorax's sagittal plane (z → −z): maps a left arm onto the right one."""

_EPS_SIN = 1e-6  # sin θ below which the plane of elevation counts as undefined


@dataclasses.dataclass(frozen=True)
class ArmAxes:
    """Unit joint axes of MyoArm's shoulder and elbow (thorax frame = humerus frame at q = 0)."""

    a: np.ndarray  # elv_angle / shoulder1_r2 / shoulder_rot axis (≈ +y)
    b: np.ndarray  # shoulder_elv axis, orthogonalised against a (≈ −x)
    e: np.ndarray  # elbow_flexion axis in the humerus frame (≈ +z)


IDEAL_AXES = ArmAxes(a=np.array([0.0, 1.0, 0.0]), b=np.array([-1.0, 0.0, 0.0]), e=np.array([0.0, 0.0, 1.0]))
"""The ideal Y–X–Y axes (documentation and tests)."""


@functools.lru_cache(maxsize=1)
def model_axes() -> ArmAxes:
    """The axes of the built MyoArm model, with a check that the shoulder has the structure assumed above."""
    import mujoco

    from atp_warp.sim.myoarm import build_model

    m = build_model()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    R0 = d.xmat[m.body("myoarm_r_root").id].reshape(3, 3)

    def axis(name: str) -> np.ndarray:
        v = R0.T @ d.xaxis[m.joint(name).id]
        return v / np.linalg.norm(v)

    a, b, e = axis("elv_angle_r"), axis("shoulder_elv_r"), axis("elbow_flexion_r")
    Rh = d.xmat[m.body("humerus_r").id].reshape(3, 3)
    if (np.abs(R0.T @ Rh - np.eye(3)).max() > 1e-9 or abs(a @ b) > 1e-3
            or any(np.abs(axis(n) - a).max() > 1e-9 for n in ("shoulder1_r2_r", "shoulder_rot_r"))):
        raise RuntimeError("MyoArm shoulder is not the plane-of-elevation chain kinematics.py assumes")
    b = b - (a @ b) * a
    return ArmAxes(a=a, b=b / np.linalg.norm(b), e=e)


def _axes(axes: ArmAxes | None) -> ArmAxes:
    return model_axes() if axes is None else axes


def _rot(axis: np.ndarray, angle: np.ndarray) -> Rotation:
    return Rotation.from_rotvec(np.outer(np.atleast_1d(np.asarray(angle, float)), axis))


def _signed_angle(axis: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Angle about ``axis`` from u to w [..., 3], both projected onto the plane normal to the axis."""
    return np.arctan2(np.cross(u, w) @ axis, (u * w).sum(-1) - (u @ axis) * (w @ axis))


def humerus_rotation(elv_angle, shoulder_elv, shoulder_rot, axes: ArmAxes | None = None) -> Rotation:
    """E(φ, θ, ρ) = R_a(φ) R_b(θ) R_a(ρ − φ): humerus orientation in the thorax frame (vectorised over frames)."""
    ax = _axes(axes)
    phi, theta, rho = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, float))
                                            for x in (elv_angle, shoulder_elv, shoulder_rot)))
    return _rot(ax.a, phi) * _rot(ax.b, theta) * _rot(ax.a, rho - phi)


def _shift_into(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Shift an unwrapped angle series by the multiple of 2π that puts the most frames inside [lo, hi]."""
    best = min((-1, 0, 1), key=lambda k: (np.sum((x + 2 * np.pi * k < lo) | (x + 2 * np.pi * k > hi)), abs(k)))
    return x + 2 * np.pi * best


def shoulder_angles(H: Rotation, range_h: np.ndarray | None = None, axes: ArmAxes | None = None) -> np.ndarray:
    """[T, 3] (elv_angle, shoulder_elv, shoulder_rot) of humerus orientations H [T] (thorax frame), continuous.

    range_h: [≥3, 2] ranges used to pick the 2π branch of φ and ρ (default: MyoArm's ``info().range_h``).
    """
    ax = _axes(axes)
    if range_h is None:
        from atp_warp.sim.myoarm import info

        range_h = info().range_h
    v = H.apply(ax.a)
    c = v @ ax.a
    perp = v - c[:, None] * ax.a
    s = np.linalg.norm(perp, axis=-1)
    theta = np.arctan2(s, c)
    ok = s > _EPS_SIN
    idx = np.arange(len(v))
    phi = np.zeros(len(v))
    if ok.any():
        phi_ok = np.unwrap(_signed_angle(ax.a, np.cross(ax.b, ax.a), perp[ok]))
        phi = np.interp(idx, idx[ok], phi_ok)
    phi = _shift_into(phi, *range_h[0])
    rem = (_rot(ax.a, phi) * _rot(ax.b, theta)).inv() * H
    c_ref = np.cross(ax.a, ax.b)  # any unit vector normal to a
    psi = _signed_angle(ax.a, c_ref, rem.apply(c_ref))
    rho = _shift_into(np.unwrap(psi + phi), *range_h[2])
    return np.stack([phi, theta, rho], axis=-1)


def anatomical_basis(bone: np.ndarray, hinge: np.ndarray) -> np.ndarray:
    """[3, 3] right-handed basis (columns x, y, z) of a humerus: y = −bone (proximal), z = hinge ⊥ y, x = y × z.

    bone: shoulder → elbow direction; hinge: elbow axis about which a positive rotation flexes (lateral for a
    right arm); both in the same frame, any length.
    """
    y = -np.asarray(bone, float)
    z = np.asarray(hinge, float)
    if np.linalg.norm(y) < 1e-12:
        raise ValueError("anatomical_basis: zero-length bone")
    y = y / np.linalg.norm(y)
    z = z - (z @ y) * y
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("anatomical_basis: hinge parallel to the bone")
    z = z / np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], axis=1)


def myoarm_basis(axes: ArmAxes | None = None) -> np.ndarray:
    """B_m: MyoArm's anatomical humerus basis in its humerus frame (bone −a, hinge e orthogonalised against a)."""
    ax = _axes(axes)
    return anatomical_basis(-ax.a, ax.e)


def arm_angles(H_s: Rotation, f_s: np.ndarray, mirror: bool = False, range_h: np.ndarray | None = None,
               axes: ArmAxes | None = None) -> np.ndarray:
    """qpos [T, 4] of a source arm: H_s [T] its anatomical humerus basis in the thorax frame, f_s [T, 3] its
    forearm direction (elbow → wrist) in that basis. mirror: a left arm, mirrored onto the right first."""
    H = H_s.as_matrix()
    f_s = np.asarray(f_s, float)
    if mirror:
        H, f_s = MIRROR @ H @ MIRROR, f_s @ MIRROR
    E = Rotation.from_matrix(H @ myoarm_basis(axes).T)
    sh = shoulder_angles(E, range_h, axes)
    return np.concatenate([sh, np.arctan2(f_s[:, 0], -f_s[:, 1])[:, None]], axis=1)


def arm_frames(qpos: np.ndarray, twist: np.ndarray | None = None, axes: ArmAxes | None = None
               ) -> tuple[Rotation, Rotation]:
    """Forward construction, the inverse of :func:`arm_angles`: (H_s [T], F_s [T]) of qpos [T, 4].

    H_s = E(q) B_m is the anatomical humerus basis in the thorax frame; F_s = Rz(α) Ry(τ) is the forearm's rotation
    in that basis, so the forearm direction is F_s · (0, −1, 0); τ (twist [T], default 0) turns the forearm about
    its own axis (pronation), which the elbow angle must ignore. Used to synthesise test motions.
    """
    qpos = np.atleast_2d(np.asarray(qpos, float))
    H_s = humerus_rotation(qpos[:, 0], qpos[:, 1], qpos[:, 2], axes) * Rotation.from_matrix(myoarm_basis(axes))
    tau = np.zeros(len(qpos)) if twist is None else np.asarray(twist, float)
    return H_s, Rotation.from_euler("ZY", np.stack([qpos[:, 3], tau], axis=-1))
