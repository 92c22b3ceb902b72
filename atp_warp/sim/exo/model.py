"""Exoskeleton description + parameters: ``assets/exo5.xml`` and ``configs/exo.yaml`` → :class:`ExoParams`.

The description file holds the kinematics and link inertias (and the J1/J2 rotor armature); the config holds
the SEA stiffness K, motor inertia B, the joint friction polynomial, torque limits and the integrator. Nothing
is duplicated between them (DESIGN.md: one source of truth), and everything else (numpy and Warp dynamics,
the kinematic map, the benches) reads an :class:`ExoParams`.

Bad input is rejected with one line (:class:`atp_warp.config.BadInput`): a description that does not compile
(MuJoCo already refuses non-positive-definite inertias), one with the wrong joint count or chain, a moving
body with a non-positive-definite inertia, and configs with K ≤ 0, B ≤ 0 or otherwise malformed entries.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from atp_warp.config import ASSETS, BadInput, CONFIGS, load_yaml

NJ = 5  # J1..J5
NSEA = 3  # J3..J5
JOINT_NAMES: tuple[str, ...] = ("J1", "J2", "J3", "J4", "J5")
METHODS = ("semi_implicit", "rk4")


@dataclasses.dataclass(frozen=True, eq=False)
class ExoParams:
    """All exoskeleton parameters, float64, link k = the body moved by joint J(k+1).

    Frames: link k's frame is its MJCF body frame; it is placed in its parent's frame by ``R0[k]``, ``p0[k]``
    (body quat/pos) and then rotated by ``q[k]`` about ``axis[k]`` (the joint sits at the body origin).
    Everything is expressed in the base frame (body ``J0_base``), in which ``gravity`` is given.
    """

    joint_names: tuple[str, ...]
    R0: np.ndarray  # [5,3,3] parent → link rotation at q = 0
    p0: np.ndarray  # [5,3] link origin in the parent frame (m)
    axis: np.ndarray  # [5,3] unit joint axis in the link frame
    mass: np.ndarray  # [5] kg
    com: np.ndarray  # [5,3] centre of mass in the link frame (m)
    inertia: np.ndarray  # [5,3,3] inertia about the com, link frame (kg m²)
    armature: np.ndarray  # [5] reflected rotor inertia on the joint (kg m², J1/J2 direct drive)
    gravity: np.ndarray  # [3] m/s², base frame
    K: np.ndarray  # [3] SEA stiffness (N m/rad), eq. seasys
    B: np.ndarray  # [3] SEA motor inertia (kg m²), eq. seasys
    friction_coeffs: np.ndarray  # [3,4] c0..c3 of tau_hat_f (see friction_torque)
    friction_smoothing: float  # rad/s, tanh width of the Coulomb term
    torque_limit: np.ndarray  # [5] N m
    jnt_range: np.ndarray  # [5,2] rad (not enforced by the dynamics; for the map and the controller)
    dt: float  # integrator step (s), ≤ 1 ms
    method: str  # "semi_implicit" | "rk4"
    description: Path  # the description file it came from
    total_mass: float  # all bodies of the description, incl. the fixed J0 base (kg)


def _one_line(msg: str) -> str:
    return " ".join(s.strip() for s in str(msg).splitlines() if s.strip())


def load_description(path: str | Path) -> mujoco.MjModel:
    """Compile the MJCF description; a missing file or a compile error is one :class:`BadInput` line."""
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = ASSETS / p
    if not p.is_file():
        raise BadInput(f"{p}: exoskeleton description not found")
    try:
        model = mujoco.MjModel.from_xml_path(str(p))
    except ValueError as e:  # MuJoCo compile errors, incl. non-positive-definite inertia
        raise BadInput(f"{p}: {_one_line(e)}") from None
    _check_chain(model, p)
    return model


def _check_chain(model: mujoco.MjModel, p: Path) -> None:
    """5 hinges named J1..J5 forming a serial chain, one per body, at the body origin, PD inertias."""
    names = tuple(model.joint(i).name for i in range(model.njnt))
    if model.njnt != NJ or model.nv != NJ:
        raise BadInput(f"{p}: expected {NJ} joints {'/'.join(JOINT_NAMES)} (J0 is the fixed base), "
                       f"found {model.njnt}: {list(names)}")
    if names != JOINT_NAMES or np.any(model.jnt_type != mujoco.mjtJoint.mjJNT_HINGE):
        raise BadInput(f"{p}: joints must be hinges named {list(JOINT_NAMES)} in chain order, found {list(names)}")
    bodies = model.jnt_bodyid
    if len(set(bodies.tolist())) != NJ:
        raise BadInput(f"{p}: each link must carry exactly one joint")
    for k in range(1, NJ):
        if model.body_parentid[bodies[k]] != bodies[k - 1]:
            raise BadInput(f"{p}: {names[k]} is not on the child body of {names[k - 1]} (serial chain expected)")
    if np.any(np.abs(model.jnt_pos) > 1e-12):
        raise BadInput(f"{p}: every joint must sit at its body origin (joint pos 0 0 0)")
    for k, b in enumerate(bodies):
        inertia = model.body_inertia[b]
        srt = np.sort(inertia)
        if model.body_mass[b] <= 0 or np.any(inertia <= 0) or srt[0] + srt[1] < srt[2] * (1 - 1e-9):
            raise BadInput(f"{p}: link of {names[k]} has a non-positive-definite inertia "
                           f"(mass {model.body_mass[b]:g}, principal moments {inertia.tolist()})")
    if np.any(model.dof_damping != 0) or np.any(model.dof_frictionloss != 0) or np.any(model.jnt_stiffness != 0):
        raise BadInput(f"{p}: joint damping/frictionloss/stiffness belong in configs/exo.yaml (friction), not here")


def _floats(cfg: dict, key: str, n: int, src: str, positive: bool = True, shape=None) -> np.ndarray:
    val = cfg
    for k in key.split("."):
        if not isinstance(val, dict) or k not in val:
            raise BadInput(f"{src}: missing key '{key}'")
        val = val[k]
    try:
        arr = np.asarray(val, dtype=float)
    except (TypeError, ValueError):
        raise BadInput(f"{src}: {key} must be numbers, got {val!r}") from None
    want = shape if shape is not None else (n,)
    if arr.shape != want or not np.all(np.isfinite(arr)):
        raise BadInput(f"{src}: {key} must be {want[0] if len(want) == 1 else want} finite numbers, got {val!r}")
    if positive and np.any(arr <= 0):
        raise BadInput(f"{src}: {key} must be > 0 for every joint, got {val!r}")
    if not positive and np.any(arr < 0):
        raise BadInput(f"{src}: {key} must be >= 0, got {val!r}")
    return arr


def _scalar(cfg: dict, key: str, src: str, default: float | None = None) -> float:
    val: Any = cfg
    for k in key.split("."):
        val = val.get(k) if isinstance(val, dict) else None
    if val is None and default is not None:
        return default
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val) or val <= 0:
        raise BadInput(f"{src}: {key} must be one positive number, got {val!r}")
    return float(val)


def _mat_from_quat(quat: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, dtype=float))
    return m.reshape(3, 3)


def params_from_model(model: mujoco.MjModel, cfg: dict[str, Any], src: str = "exo config",
                      description: Path | None = None) -> ExoParams:
    """:class:`ExoParams` from a compiled (and checked) description and a config mapping."""
    K = _floats(cfg, "sea.stiffness_nm_per_rad", NSEA, src)
    B = _floats(cfg, "sea.motor_inertia_kgm2", NSEA, src)
    fc = _floats(cfg, "friction.poly_coeffs", NSEA, src, positive=False, shape=(NSEA, 4))
    fs = _scalar(cfg, "friction.smoothing_rad_s", src)
    tl = _floats(cfg, "torque_limit_nm", NJ, src)
    integ = cfg.get("integrator", {}) or {}
    dt = _scalar(cfg, "integrator.dt_s", src, default=1e-3)
    if dt > 1e-3 + 1e-12:
        raise BadInput(f"{src}: integrator.dt_s must be <= 0.001 (>= 1 kHz), got {dt}")
    method = integ.get("method", "semi_implicit")
    if method not in METHODS:
        raise BadInput(f"{src}: integrator.method must be one of {METHODS}, got {method!r}")
    joints = cfg.get("joints", list(JOINT_NAMES))
    if list(joints) != list(JOINT_NAMES):
        raise BadInput(f"{src}: joints must be {list(JOINT_NAMES)}, got {joints!r}")

    bodies = model.jnt_bodyid
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    base = model.body_parentid[bodies[0]]
    R_base = data.xmat[base].reshape(3, 3)
    R0 = np.stack([_mat_from_quat(model.body_quat[b]) for b in bodies])
    Ri = np.stack([_mat_from_quat(model.body_iquat[b]) for b in bodies])
    inertia = np.einsum("kij,kj,klj->kil", Ri, model.body_inertia[bodies], Ri)
    return ExoParams(
        joint_names=JOINT_NAMES,
        R0=R0,
        p0=model.body_pos[bodies].copy(),
        axis=model.jnt_axis.copy(),
        mass=model.body_mass[bodies].copy(),
        com=model.body_ipos[bodies].copy(),
        inertia=inertia,
        armature=model.dof_armature.copy(),
        gravity=R_base.T @ model.opt.gravity,
        K=K, B=B, friction_coeffs=fc, friction_smoothing=fs, torque_limit=tl,
        jnt_range=model.jnt_range.copy(), dt=dt, method=method,
        description=description or Path("<model>"),
        total_mass=float(model.body_mass.sum()),
    )


def load_exo(config: str | Path | dict[str, Any] = "exo") -> ExoParams:
    """Load ``configs/<config>.yaml`` (a name, a path, or an already-parsed mapping) and its description."""
    if isinstance(config, dict):
        cfg, src = config, "exo config"
    else:
        path = Path(config)
        if path.suffix not in (".yaml", ".yml"):
            path = CONFIGS / f"{config}.yaml"
        cfg, src = load_yaml(path), str(path)
    desc = cfg.get("description", "exo5.xml")
    model = load_description(desc)
    dpath = Path(desc) if Path(desc).is_absolute() else ASSETS / desc
    return params_from_model(model, cfg, src, description=dpath)


@functools.lru_cache(maxsize=2)
def default_params() -> ExoParams:
    """The shipped exoskeleton (``configs/exo.yaml``), cached; treat as read-only."""
    return load_exo("exo")


@functools.lru_cache(maxsize=2)
def default_mjmodel() -> mujoco.MjModel:
    """The compiled shipped description (MuJoCo reference in tests and the kinematic map)."""
    return load_description(default_params().description)
