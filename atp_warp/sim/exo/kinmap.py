"""Kinematic map between MyoArm coordinates q_h [4] and exoskeleton coordinates q_m [5] (equ:jacobmh, equ:tau_ref).

Frames (both read from the compiled models, nothing hard-coded but the convention P):
* MyoArm: the humerus orientation relative to the thorax (body ``torso``) at the expanded pose q15 = G q_h, a
  product of exponentials over the 13 shoulder-girdle + glenohumeral joints with their zero-pose axes read from
  ``build_model()`` (``jnt_axis`` through ``mj_kinematics``). The girdle rotations cancel pairwise (the
  ``unrot*`` joints undo the clavicle/scapula ones; their translation, the eccentric shoulder motion, is what
  the exo's passive base J0 absorbs), leaving Rot(w_e, φ) Rot(w_s, θ) Rot(w_r, ψ − φ) with
  φ = elv_angle, θ = shoulder_elv, ψ = shoulder_rot. The map checks that cancellation on random poses at build
  time and then evaluates only the 4 glenohumeral joints (the cached fit; exact, and tested against
  ``mj_kinematics``).
* Exo: link 3 (upper arm) relative to J0_base, Rot(b₁, q₁) Rot(b₂, q₂) Rot(b₃, q₃) with b_k its joint axes.
* Convention P: the thorax frame is OpenSim's (x anterior, y up, z right), the exo base is (x anterior, y left,
  z up); both models are aligned at their zero poses (arm down), so R_exo(q_m) = Pᵀ R_hum(q_h) R_hum(0)ᵀ P.
* Elbow: the exo's J4 axis is fitted to MyoArm's elbow_flexion axis (checked here to 1e-5), so q_m4 = q_h4 and
  the exo forearm frame equals the MyoArm ulna frame. J5 (forearm rotation) has no MyoArm counterpart
  (pro_sup is deleted in MyoArm-24): f gives q_m5 = 0, J's last row is 0 and τ_r5 = 0 — the map is 4×4 on J1..J4.

f (q_h → q_m) and f⁻¹ are closed form (Paden–Kahan subproblems 2 and 1 on the two 3-axis chains); f⁻¹ is then
polished by at most ``max_newton`` Newton steps on the chain product (0–1 in practice). Singularities:
* the paper's: θ = shoulder_elv = 0 (arm down, exo J1 = J2 = 0): φ is undefined and J loses rank. τ_r uses a
  damped inverse there, and :meth:`KinMap.conditioning` (σ_min of the MyoArm rate map, 0 at the singularity)
  is exposed for the anomaly score and the refiner;
* the exo's own: J2 = ±π/2 (humerus along the J1 axis) — q_m is not smooth there, but τ_r = J⁻ᵀτ_h is computed
  as E_mᵀ Pᵀ E_h⁻ᵀ τ_h (E: joint rates → humerus angular velocity), which stays finite.
Branches: f picks the (q₁, q₂) solution inside the exo's J1/J2 ranges with the smaller |q₁| + |q₂|; f⁻¹ picks
θ ≥ 0 (MyoArm's range). Angles are wrapped to (−π, π].
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from atp_warp.config import BadInput, load_config

from .dynamics import rotation
from .model import ExoParams, default_params

P_THORAX_EXO = np.column_stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
"""Columns: the exo base axes (x anterior, y left, z up) in the OpenSim thorax frame (x anterior, y up, z right)."""

_SHOULDER = ("elv_angle_r", "shoulder_elv_r", "shoulder1_r2_r", "shoulder_rot_r")


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _cross(a, b) -> np.ndarray:
    """a × b of two 3-vectors (np.cross costs ~10 µs per call on vectors this small; this ~1 µs)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _perp(w) -> np.ndarray:
    """A vector perpendicular to the unit axis w (the reference point of subproblem 1 about w)."""
    p = _cross(w, [1.0, 0.0, 0.0])
    return p if np.linalg.norm(p) > 0.5 else _cross(w, [0.0, 1.0, 0.0])


def _sp1(w: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
    """Paden–Kahan 1: the angle θ with Rot(w, θ) p = q (projections on the plane ⟂ w)."""
    u = p - w * (w @ p)
    v = q - w * (w @ q)
    return float(np.arctan2(w @ _cross(u, v), u @ v))


def _sp2(w1: np.ndarray, w2: np.ndarray, p: np.ndarray, q: np.ndarray) -> list[tuple[float, float]]:
    """Paden–Kahan 2: both (θ₁, θ₂) with Rot(w1, θ₁) Rot(w2, θ₂) p = q (axes through the origin)."""
    a = w1 @ w2
    alpha = (w1 @ q - a * (w2 @ p)) / (1 - a * a)
    beta = (w2 @ p - a * (w1 @ q)) / (1 - a * a)
    n = _cross(w1, w2)
    g2 = (p @ p - alpha**2 - beta**2 - 2 * alpha * beta * a) / (n @ n)
    g = np.sqrt(max(g2, 0.0))
    out = []
    for s in (1.0, -1.0):
        c = alpha * w1 + beta * w2 + s * g * n
        out.append((_sp1(w1, c, q), _sp1(w2, p, c)))
    return out


def _rot_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (axis·angle)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.reshape(9))
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, quat, 1.0)
    return v


def _poe(w: np.ndarray, g: np.ndarray, q_h: np.ndarray) -> np.ndarray:
    R = np.eye(3)
    for wj, qj in zip(w, g @ q_h):
        R = R @ rotation(wj, qj)
    return R


def _drop_cancelling(w: np.ndarray, g: np.ndarray, keep: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Keep only the glenohumeral joints when the girdle rotations cancel exactly (checked on random poses to
    1e-12); otherwise keep the full chain (f stays exact either way, only slower)."""
    rng = np.random.default_rng(0)
    for q_h in rng.uniform(-2.0, 2.0, (8, 4)):
        if np.abs(_poe(w, g, q_h) - _poe(w[keep], g[keep], q_h)).max() > 1e-12:
            return w, g
    return w[keep], g[keep]


@dataclasses.dataclass(frozen=True, eq=False)
class KinMap:
    """The map, its Jacobian and the damped torque transfer; build with :meth:`from_models`."""

    w: np.ndarray  # [n,3] zero-pose axes (exo base frame) of the MyoArm chain joints torso → humerus
    g: np.ndarray  # [n,4] rows of G for those joints (q_j = g_j · q_h); n = 4 once the girdle is seen to cancel
    w_e: np.ndarray  # elv_angle axis (exo base frame, zero pose)
    w_s: np.ndarray  # shoulder_elv axis
    w_r: np.ndarray  # shoulder_rot axis (== shoulder1_r2's, checked)
    b: np.ndarray  # [3,3] exo J1..J3 zero-pose axes (base frame)
    range_m: np.ndarray  # [5,2] exo joint ranges
    range_h: np.ndarray  # [4,2] MyoArm q_h ranges
    damping_max: float  # λ_max of the damped inverse
    damping_threshold: float  # damping starts when σ_min(E_h) < this
    max_newton: int = 8

    @classmethod
    def from_models(cls, myo_model: mujoco.MjModel | None = None, exo: ExoParams | None = None,
                    damping_max: float | None = None, damping_threshold: float | None = None) -> "KinMap":
        """Read both models' frames (defaults: ``build_model()`` and the shipped exo), damping from configs/exo.yaml."""
        from atp_warp.sim import myoarm

        m = myoarm.build_model() if myo_model is None else myo_model
        G = myoarm.coupling_matrix(m)
        exo = default_params() if exo is None else exo
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        torso, hum, ulna = (m.body(n).id for n in ("torso", "humerus_r", "ulna_r"))
        Rt = d.xmat[torso].reshape(3, 3)
        to_exo = P_THORAX_EXO.T @ Rt.T  # world vector → exo base frame (zero poses aligned, POE axes)
        chain = []
        b_id = hum
        while b_id != torso:
            chain[:0] = [j for j in range(m.njnt) if m.jnt_bodyid[j] == b_id]
            b_id = m.body_parentid[b_id]
        chain = [j for j in chain if np.any(G[m.jnt_qposadr[j]] != 0)]
        w = np.array([to_exo @ d.xaxis[j] for j in chain])
        g = np.array([G[m.jnt_qposadr[j]] for j in chain])
        names = [m.joint(j).name for j in chain]
        ax = {n: w[names.index(n)] for n in _SHOULDER}
        if np.linalg.norm(ax["shoulder1_r2_r"] - ax["shoulder_rot_r"]) > 1e-9:
            raise RuntimeError("MyoArm: shoulder1_r2 and shoulder_rot axes differ; the closed-form f⁻¹ assumes them equal")
        # elbow alignment: exo J4 axis (link-3 frame == humerus frame under the map) vs MyoArm's elbow axis
        e_h = to_exo @ d.xaxis[[j for j in range(m.njnt) if m.jnt_bodyid[j] == ulna][0]]
        a4 = exo.R0[3] @ exo.axis[3]
        if np.linalg.norm(e_h - a4) > 1e-5 or np.any(np.abs(exo.R0[:3] - np.eye(3)) > 1e-12):
            raise BadInput(f"{exo.description}: J4 axis {a4.round(6).tolist()} is not MyoArm's elbow axis "
                           f"{e_h.round(6).tolist()} in the exo base frame (or links 1-3 are rotated at q = 0)")
        w, g = _drop_cancelling(w, g, [names.index(n) for n in _SHOULDER])
        R = np.eye(3)
        b = []
        for k in range(3):  # zero-pose axes of the exo chain (product-of-exponentials form)
            R = R @ exo.R0[k]
            b.append(R @ exo.axis[k])
        cfg = load_config("exo").get("kinmap", {}) or {}
        return cls(w=w, g=g, w_e=ax["elv_angle_r"], w_s=ax["shoulder_elv_r"], w_r=ax["shoulder_rot_r"],
                   b=np.array(b), range_m=exo.jnt_range.copy(), range_h=myoarm.info().range_h.copy(),
                   damping_max=float(cfg.get("damping_max", 0.05) if damping_max is None else damping_max),
                   damping_threshold=float(cfg.get("damping_threshold", 0.1) if damping_threshold is None
                                           else damping_threshold))

    # ---- MyoArm side -------------------------------------------------------------------------------------
    def humerus_rotation(self, q_h: np.ndarray) -> np.ndarray:
        """R_exo-equivalent of the MyoArm humerus: Pᵀ R_hum(q_h) R_hum(0)ᵀ P (exo base frame)."""
        return _poe(self.w, self.g, np.asarray(q_h, dtype=float))

    def _E_h(self, q_h: np.ndarray) -> np.ndarray:
        """[3,3]: humerus angular velocity (exo base frame) per rate of elv_angle, shoulder_elv, shoulder_rot."""
        q = self.g @ np.asarray(q_h, dtype=float)
        R = np.eye(3)
        E = np.zeros((3, 4))
        for wj, gj, qj in zip(self.w, self.g, q):
            E += np.outer(R @ wj, gj)
            R = R @ rotation(wj, qj)
        return E[:, :3]

    # ---- exo side ----------------------------------------------------------------------------------------
    def exo_rotation(self, q_m: np.ndarray) -> np.ndarray:
        """Upper-arm (link 3) orientation of the exo in its base frame."""
        return rotation(self.b[0], q_m[0]) @ rotation(self.b[1], q_m[1]) @ rotation(self.b[2], q_m[2])

    def _E_m(self, q_m: np.ndarray) -> np.ndarray:
        R1 = rotation(self.b[0], q_m[0])
        return np.column_stack([self.b[0], R1 @ self.b[1], R1 @ rotation(self.b[1], q_m[1]) @ self.b[2]])

    # ---- the map -----------------------------------------------------------------------------------------
    @functools.cached_property
    def _perp_m(self) -> np.ndarray:  # about the exo's J3 axis (constant: computed once)
        return _perp(self.b[2])

    @functools.cached_property
    def _perp_h(self) -> np.ndarray:  # about the humerus' shoulder_rot axis
        return _perp(self.w_r)

    def forward(self, q_h: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
        """f: q_h [4] → q_m [5] (q_m5 = 0, J5 is not mapped).

        Of the two exact (J1, J2, J3) solutions, ``near`` (a q_m, e.g. the last one or the measured one) picks
        the one closest to it in wrapped angle — the mechanism cannot jump between them; without it, the one
        inside the exo's J1/J2 ranges with the smaller |q₁| + |q₂| (which flips by ~π where a pose crosses a
        range edge)."""
        q_h = np.asarray(q_h, dtype=float)
        Rt = self.humerus_rotation(q_h)
        sols = []
        p = self._perp_m
        for q1, q2 in _sp2(self.b[0], self.b[1], self.b[2], Rt @ self.b[2]):
            R12 = rotation(self.b[0], q1) @ rotation(self.b[1], q2)
            q3 = _sp1(self.b[2], p, R12.T @ Rt @ p)
            qm = _wrap(np.array([q1, q2, q3]))
            if near is not None:
                sols.append((float(np.abs(_wrap(qm - np.asarray(near, float)[:3])).sum()), 0.0, qm))
                continue
            inside = np.all((qm[:2] >= self.range_m[:2, 0] - 1e-9) & (qm[:2] <= self.range_m[:2, 1] + 1e-9))
            sols.append((not inside, abs(qm[0]) + abs(qm[1]), qm))
        qm = min(sols, key=lambda s: (s[0], s[1]))[2]
        return np.array([qm[0], qm[1], qm[2], q_h[3], 0.0])

    def inverse(self, q_m: np.ndarray) -> np.ndarray:
        """f⁻¹: q_m [5] (or [4]) → q_h [4]; closed form + ≤ max_newton Newton steps on the full chain."""
        q_m = np.asarray(q_m, dtype=float)
        Rt = self.exo_rotation(q_m)
        sols = _sp2(self.w_e, self.w_s, self.w_r, Rt @ self.w_r)
        phi, theta = max(sols, key=lambda s: s[1])  # θ ≥ 0 branch
        if abs(theta) < 1e-12:
            phi = 0.0  # arm down: the plane of elevation is undefined, pick 0
        R12 = rotation(self.w_e, phi) @ rotation(self.w_s, theta)
        p = self._perp_h
        psi_rel = _sp1(self.w_r, p, R12.T @ Rt @ p)  # ψ − φ
        q_h = np.array([phi, theta, _wrap(psi_rel + phi), q_m[3]])
        for _ in range(self.max_newton):
            r = _rot_log(Rt @ self.humerus_rotation(q_h).T)
            if np.linalg.norm(r) < 1e-13:
                break
            q_h[:3] += np.linalg.lstsq(self._E_h(q_h), r, rcond=1e-9)[0]
        q_h[[0, 2]] = _wrap(q_h[[0, 2]])
        return q_h

    def _exo_pose(self, q_h: np.ndarray, q_m: np.ndarray | None) -> np.ndarray:
        return self.forward(q_h) if q_m is None else np.asarray(q_m, dtype=float)

    def jacobian(self, q_h: np.ndarray, q_m: np.ndarray | None = None) -> np.ndarray:
        """J(q_h) [5,4] with q̇_m = J q̇_h (row 5 zero: J5 unmapped), on the branch of ``q_m`` (the exo's pose;
        default f(q_h)). Unbounded near the exo's J2 = ±π/2."""
        q_h = np.asarray(q_h, dtype=float)
        J = np.zeros((5, 4))
        J[:3, :3] = np.linalg.solve(self._E_m(self._exo_pose(q_h, q_m)), self._E_h(q_h))
        J[3, 3] = 1.0
        return J

    def conditioning(self, q_h: np.ndarray) -> float:
        """σ_min of E_h (humerus angular velocity per q̇_h, dimensionless): 0 at the paper's singularity (arm down,
        J1 = J2 = 0), ≈ sin(shoulder_elv) near it, 0.62 at 90° elevation. The measure for the anomaly score and
        the refiner (``damping_threshold`` is in the same unit)."""
        return float(np.linalg.svd(self._E_h(q_h), compute_uv=False)[-1])

    def manipulability(self, q_h: np.ndarray, q_m: np.ndarray | None = None) -> float:
        """|det J| over J1..J4 (= |det E_h| / |det E_m|)."""
        q_h = np.asarray(q_h, dtype=float)
        return float(abs(np.linalg.det(self._E_h(q_h)) / np.linalg.det(self._E_m(self._exo_pose(q_h, q_m)))))

    def torque_to_exo(self, q_h: np.ndarray, tau_h: np.ndarray, damped: bool = True,
                      q_m: np.ndarray | None = None) -> np.ndarray:
        """τ_r [5] = J⁻ᵀ(q_h) τ_h (equ:tau_ref), τ_r5 = 0; E_m at the exo pose ``q_m`` (measured; default f(q_h),
        whose branch choice is a guess where a pose is near the exo's range edges).

        Computed as E_mᵀ (E_h⁻ᵀ τ_h): E_h⁻ᵀ τ_h is the moment on the humerus that does the same work as τ_h,
        E_mᵀ its exo-joint components — finite at the exo's own singularity. Near the paper's singularity
        (σ_min(E_h) < ``damping_threshold``) E_h⁻ᵀ is replaced by the damped U diag(σ/(σ² + λ²)) Vᵀ with
        λ² = λ_max²(1 − (σ_min/threshold)²) (variable damping); away from it the inverse is exact, so
        τ_rᵀ q̇_m = τ_hᵀ q̇_h.
        """
        q_h = np.asarray(q_h, dtype=float)
        tau_h = np.asarray(tau_h, dtype=float)
        moment = damped_inverse_transpose(self._E_h(q_h), tau_h[:3], self.damping_max,
                                          self.damping_threshold if damped else 0.0)
        tau_r = np.zeros(5)
        tau_r[:3] = self._E_m(self._exo_pose(q_h, q_m)).T @ moment
        tau_r[3] = tau_h[3]
        return tau_r


def damped_inverse_transpose(E: np.ndarray, v: np.ndarray, damping_max: float, threshold: float) -> np.ndarray:
    """E⁻ᵀ v for a 3×3 E (``E`` = U diag(σ) Vᵀ: U diag(1/σ) Vᵀ v), damped where σ_min(E) < ``threshold``:
    U diag(σ/(σ² + λ²)) Vᵀ v with λ² = λ_max²(1 − (σ_min/threshold)²) (variable damping; exact above it)."""
    U, s, Vt = np.linalg.svd(E)
    lam2 = 0.0
    if s[-1] < threshold:
        lam2 = damping_max**2 * (1.0 - (s[-1] / threshold) ** 2)
    return U @ ((s / (s * s + lam2)) * (Vt @ np.asarray(v, float)))


@functools.lru_cache(maxsize=1)
def default_kinmap() -> KinMap:
    """The map between ``build_model()`` and the shipped exo (cached)."""
    return KinMap.from_models()


def forward(q_h: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
    """f(q_h) → q_m [5] with the default map."""
    return default_kinmap().forward(q_h, near)


def inverse(q_m: np.ndarray) -> np.ndarray:
    """f⁻¹(q_m) → q_h [4] with the default map."""
    return default_kinmap().inverse(q_m)


def jacobian(q_h: np.ndarray, q_m: np.ndarray | None = None) -> np.ndarray:
    """J(q_h) [5,4] with the default map."""
    return default_kinmap().jacobian(q_h, q_m)


def torque_to_exo(q_h: np.ndarray, tau_h: np.ndarray, damped: bool = True, q_m: np.ndarray | None = None) -> np.ndarray:
    """τ_r = J⁻ᵀ τ_h [5] with the default map."""
    return default_kinmap().torque_to_exo(q_h, tau_h, damped, q_m)


def conditioning(q_h: np.ndarray) -> float:
    """Singularity measure σ_min(E_h) with the default map."""
    return default_kinmap().conditioning(q_h)
