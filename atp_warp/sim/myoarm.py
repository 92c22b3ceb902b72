"""MyoArm-24: the paper's musculoskeletal arm, built from ``myo-sim`` through MjSpec.

Paper, "Anatomical Torque Learning": 24 shoulder/elbow muscle tendons, 15 joints, 4 independent
coordinates q_h (elv_angle, shoulder_elv, shoulder_rot, elbow_flexion) that drive the other 11 joints
through joint equalities. The wrist and finger muscles are removed and pro_sup, the wrist and the finger
joints are deleted, so forearm and hand are welded to the ulna and keep their mass.

All 11 equalities of the model are linear couplings q_j = c_j * q_k (polycoef offsets and higher terms are
zero, checked in :func:`coupling_matrix`), so the 15-joint pose follows exactly from q_h as q15 = G q_h.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings

import mujoco
import numpy as np

MUSCLES: tuple[str, ...] = (
    "DELT1", "DELT2", "DELT3", "SUPSP", "INFSP", "SUBSC", "TMIN", "TMAJ", "PECM1", "PECM2", "PECM3",
    "LAT1", "LAT2", "LAT3", "CORB", "TRIlong", "TRIlat", "TRImed", "ANC", "SUP", "BIClong", "BICshort",
    "BRA", "BRD",
)
"""The 24 kept muscles, in actuator order."""

LIGAMENTS: tuple[str, ...] = (
    "s_glenohum_ligament", "m_glenohum_ligament", "i_glenohum_ligament", "coracohum_ligament",
)
"""Passive glenohumeral ligament tendons kept with the muscles."""

INDEPENDENT: tuple[str, ...] = ("elv_angle", "shoulder_elv", "shoulder_rot", "elbow_flexion")
"""The 4 independent coordinates q_h, in CONTRACTS §1 order (MyoArm joint names without the ``_r``)."""

PAPER_LABELS: tuple[str, ...] = ("Sh1", "Sh2", "Sh3", "Elb")
"""Column labels the paper's Table IV uses for the 4 coordinates."""

NQ, NU, NEQ = 15, 24, 11


@dataclasses.dataclass(frozen=True)
class MyoArmInfo:
    """Static facts of the built model that every other module reads (one source of truth)."""

    joint_names: tuple[str, ...]  # 15 joint names as in the MjModel
    independent_idx: np.ndarray  # [4] qpos indices of q_h
    G: np.ndarray  # [15, 4] coupling matrix, q15 = G q_h
    jnt_range: np.ndarray  # [15, 2] joint ranges in rad
    range_h: np.ndarray  # [4, 2] ranges of q_h, tightened so that G q_h stays inside all 15 ranges
    muscle_names: tuple[str, ...]
    tendon_names: tuple[str, ...]  # 28: 4 ligaments + 24 muscle tendons
    muscle_tendon_idx: np.ndarray  # [24] tendon index of each actuator


def build_spec(keep_contacts: bool = False) -> mujoco.MjSpec:
    """MjSpec of MyoArm-24 from ``myo_sim.build.compose.build_spec("myoarm_r")``.

    keep_contacts: the full model has a few collision pairs (torso/arm); the paper's torque reference is a
    muscle-tracking quantity, and joint ranges already keep the arm out of the torso, so contacts are
    disabled by default (faster, identical on both backends). Joint limits and the 11 equalities stay.
    """
    from myo_sim.build.compose import build_spec as _myo_build_spec

    with quiet_mujoco():  # "Attaching a spec with an empty prefix ..." (harmless; we never save the XML)
        spec = _myo_build_spec("myoarm_r")
    for act in list(spec.actuators):
        if act.name not in MUSCLES:
            tendon = spec.tendon(act.target)
            spec.delete(act)
            if tendon is not None:
                spec.delete(tendon)
    with quiet_mujoco():
        model = spec.compile()
    keep_joints = _shoulder_elbow_joint_names(model)
    for i in range(model.njnt):
        name = model.joint(i).name
        if name not in keep_joints:
            spec.delete(spec.joint(name))
    _delete_unused_sites(spec)
    if not keep_contacts:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return spec


def _delete_unused_sites(spec: mujoco.MjSpec) -> None:
    """Delete the sites no kept tendon passes through or wraps by (1026 of 1169: via points of the deleted
    muscles). Sites are massless, so the physics is unchanged (same qpos and tendon lengths to the last digit
    after 2200 steps), and mj_step gets 23 % cheaper (34.5 → 26.5 µs on the dev box)."""
    with quiet_mujoco():
        model = spec.compile()
    used = set()
    for i in range(model.nwrap):
        kind = int(model.wrap_type[i])
        if kind == int(mujoco.mjtWrap.mjWRAP_SITE):
            used.add(int(model.wrap_objid[i]))
        elif kind not in (int(mujoco.mjtWrap.mjWRAP_NONE), int(mujoco.mjtWrap.mjWRAP_JOINT),
                          int(mujoco.mjtWrap.mjWRAP_PULLEY)):
            side = int(round(model.wrap_prm[i]))  # geom wraps: the side site's id, or -1
            if side >= 0:
                used.add(side)
    for name in [model.site(i).name for i in range(model.nsite) if i not in used]:
        spec.delete(spec.site(name))


@contextlib.contextmanager
def quiet_mujoco():
    """Silence MuJoCo's C warnings (stderr and MUJOCO_LOG.TXT) and Python UserWarnings while building."""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        mujoco.set_mju_user_warning(previous)


def _shoulder_elbow_joint_names(model: mujoco.MjModel) -> set[str]:
    """Joints of the shoulder girdle, humerus and ulna: everything up to and including elbow_flexion."""
    names = [model.joint(i).name for i in range(model.njnt)]
    last = names.index("elbow_flexion_r")
    return set(names[: last + 1])


@functools.lru_cache(maxsize=4)
def build_model(keep_contacts: bool = False) -> mujoco.MjModel:
    """Compiled MyoArm-24 (cached; treat it as read-only, copy it before changing parameters)."""
    spec = build_spec(keep_contacts)
    with quiet_mujoco():
        model = spec.compile()
    if (model.nq, model.nu, model.neq) != (NQ, NU, NEQ):
        raise RuntimeError(f"MyoArm-24 build gave nq={model.nq}, nu={model.nu}, neq={model.neq}")
    return model


def coupling_matrix(model: mujoco.MjModel) -> np.ndarray:
    """G [15, 4] with q15 = G q_h, read from the model's joint equalities.

    Each equality eq_i couples joint obj1 to joint obj2 by the polynomial
    q1 = c0 + c1 q2 + c2 q2² + ... (eq_data[:5]); MyoArm's are all linear with c0 = 0, which is checked.
    Independent joints map to themselves.
    """
    names = [model.joint(i).name.removesuffix("_r") for i in range(model.njnt)]
    ind = [names.index(n) for n in INDEPENDENT]
    G = np.zeros((model.nq, 4))
    for k, j in enumerate(ind):
        G[model.jnt_qposadr[j], k] = 1.0
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            raise RuntimeError(f"equality {e} is not a joint coupling")
        poly = model.eq_data[e, :5]
        if abs(poly[0]) > 1e-12 or np.any(np.abs(poly[2:]) > 1e-12):
            raise RuntimeError(f"equality {model.equality(e).name} is not linear: {poly}")
        j1, j2 = model.eq_obj1id[e], model.eq_obj2id[e]
        if j2 not in ind:
            raise RuntimeError(f"equality {model.equality(e).name} is not driven by an independent joint")
        G[model.jnt_qposadr[j1], ind.index(j2)] = poly[1]
    return G


def _independent_ranges(G: np.ndarray, jnt_range: np.ndarray, ind: np.ndarray) -> np.ndarray:
    """Ranges of q_h such that every coupled joint q_j = G[j,k] q_h[k] also stays inside its own range."""
    rng = jnt_range[ind].copy()
    for j in range(G.shape[0]):
        cols = np.nonzero(G[j])[0]
        if len(cols) != 1 or j in ind:
            continue
        k, c = cols[0], G[j, cols[0]]
        lo, hi = sorted((jnt_range[j, 0] / c, jnt_range[j, 1] / c))
        rng[k, 0] = max(rng[k, 0], lo)
        rng[k, 1] = min(rng[k, 1], hi)
    return rng


@functools.lru_cache(maxsize=1)
def info() -> MyoArmInfo:
    """The :class:`MyoArmInfo` of the default build."""
    model = build_model()
    names = tuple(model.joint(i).name for i in range(model.njnt))
    short = [n.removesuffix("_r") for n in names]
    ind = np.array([short.index(n) for n in INDEPENDENT])
    G = coupling_matrix(model)
    jnt_range = model.jnt_range.copy()
    tendon_names = tuple(model.tendon(i).name for i in range(model.ntendon))
    muscle_tendon_idx = model.actuator_trnid[:, 0].copy()
    return MyoArmInfo(
        joint_names=names,
        independent_idx=ind,
        G=G,
        jnt_range=jnt_range,
        range_h=_independent_ranges(G, jnt_range, ind),
        muscle_names=tuple(model.actuator(i).name for i in range(model.nu)),
        tendon_names=tendon_names,
        muscle_tendon_idx=muscle_tendon_idx,
    )


def expand_pose(q_h: np.ndarray) -> np.ndarray:
    """15-joint pose p = G q_h for q_h [..., 4] (the reference pose p_r of the imitation MDP)."""
    return np.asarray(q_h) @ info().G.T


def muscle_torque(qfrc_actuator: np.ndarray) -> np.ndarray:
    """τ_h [..., 4]: muscle torque on the independent coordinates (equ:tau_ref's τ_h).

    Virtual work: with q15 = G q_h every admissible variation is δq15 = G δq_h, and the actuator forces do
    work δW = qfrc_actuatorᵀ δq15 = (Gᵀ qfrc_actuator)ᵀ δq_h, so the generalised force on q_h is
    τ_h = Gᵀ qfrc_actuator. Accepts numpy arrays or torch tensors.
    """
    G = info().G
    if hasattr(qfrc_actuator, "new_tensor"):  # torch
        return qfrc_actuator @ qfrc_actuator.new_tensor(G)
    return np.asarray(qfrc_actuator) @ G
