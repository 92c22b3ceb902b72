"""The parameters of one controller/human pair, named by dotted config paths, and their validation.

Names (every one has its default in the config it comes from; ``[j]`` picks one joint of a per-joint vector,
e.g. ``controller.K_v[2]``, ``cuff.stiffness_nm_rad[3]``; a scalar given for a vector is broadcast):

* ``controller.set`` (a set of configs/controller.yaml, default ``exo``) and ``controller.<gain>`` for every gain
  of :class:`~atp_warp.control.passivity.gains.Gains` but the plant's K, B (K_p, K_d, K_v, K_q, K_s, K_theta,
  K_e, alpha_theta, beta_e, beta_q, k_g, zeta, sgn_eps, tau_dot_cutoff_hz, theta_d_filter_hz);
* ``tanks.enabled`` and ``tanks.{torque,observer}.{U,L,delta,H0,eps_w,tau_s,P_max_w,rise_s,order}`` (configs/tanks.yaml);
* ``refiner.enabled`` (default false) and ``refiner.{Q,R,w_s}`` (configs/refiner.yaml);
* every entry of configs/wearer.yaml but its model constants: ``wearer.*``, ``cuff.*``, ``assist.*``,
  ``plant.friction_scale``, ``disturbance.{collision,reversal,fight}.*``, ``motion.clip``.

:func:`build_pair` turns one assignment {name: value} into a :class:`Pair`; out-of-range values raise
:class:`BadInput` naming the key. The gain conditions (equ:con1–3, k_g > ζ, P_r > 0) and the tank conditions
(observer_lag, observer_reserve) are *not* checked here: :func:`gain_violations` reports them so that a sweep can
reject such pairs before it runs (``plan.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from atp_warp.config import BadInput, load_config
from atp_warp.control.passivity import conditions
from atp_warp.control.passivity.gains import Gains, TankParams, control_dt, load_gains, tank_from_dict
from atp_warp.control.refiner import RefinerConfig
from atp_warp.sim.exo.model import default_params

from .wearer import NJ, Wearer, model_constants

GAIN_FIELDS = ("K_p", "K_d", "K_v", "K_q", "K_s", "K_theta", "K_e", "alpha_theta", "beta_e", "beta_q", "k_g",
               "zeta", "sgn_eps", "tau_dot_cutoff_hz", "theta_d_filter_hz")
TANK_FIELDS = ("U", "L", "delta", "H0", "eps_w", "tau_s", "P_max_w", "rise_s", "order")
REFINER_FIELDS = ("Q", "R", "w_s")
CONSTANTS = ("wearer.armature_kgm2", "assist.reference_mass_kg", "assist.reference_height_m", "motion.spec",
             "motion.max_speed_rad_s")
_INDEX = re.compile(r"^(?P<base>[A-Za-z0-9_.]+)\[(?P<j>\d+)\]$")


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


@functools.lru_cache(maxsize=1)
def _wearer_defaults() -> dict[str, Any]:
    return _flatten(load_config("wearer"))


@functools.lru_cache(maxsize=8)
def _base_gains(name: str) -> Gains:
    return load_gains(name)


@functools.lru_cache(maxsize=8)
def _plant_mismatch(name: str) -> str | None:
    """Why gain set ``name`` does not fit the exo (its SEA K, B differ from the plant's), or None: per set, not
    per pair."""
    g, exo = _base_gains(name), default_params()
    if np.allclose(g.K, exo.K) and np.allclose(g.B, exo.B):
        return None
    return (f"controller.set '{name}' is tuned for another plant (K {g.K.tolist()}, B {g.B.tolist()}; the exo "
            f"has K {exo.K.tolist()}, B {exo.B.tolist()})")


@functools.lru_cache(maxsize=8)
def _defaults(controller_set: str) -> dict[str, Any]:
    g = _base_gains(controller_set)
    out: dict[str, Any] = {"controller.set": controller_set}
    for k in GAIN_FIELDS:
        v = getattr(g, k)
        out[f"controller.{k}"] = v.tolist() if isinstance(v, np.ndarray) else v
    tk = load_config("tanks")
    out["tanks.enabled"] = True
    for t in ("torque", "observer"):
        for k in TANK_FIELDS:
            out[f"tanks.{t}.{k}"] = (tk.get(t) or {}).get(k, 1 if k == "order" else 0.0)
    rc = RefinerConfig.load()
    out["refiner.enabled"] = False
    out["refiner.Q"], out["refiner.R"], out["refiner.w_s"] = rc.Q.tolist(), rc.R.tolist(), rc.w_s
    out.update({k: v for k, v in _wearer_defaults().items() if k not in CONSTANTS})
    return out


def defaults(controller_set: str = "exo") -> dict[str, Any]:
    """Every pair parameter with its default (vectors as lists), the gains of ``controller_set``."""
    return {k: (list(v) if isinstance(v, list) else v) for k, v in _defaults(controller_set).items()}


def split_name(name: str) -> tuple[str, int | None]:
    """``'cuff.stiffness_nm_rad[3]'`` → (``'cuff.stiffness_nm_rad'``, 3); plain names → (name, None)."""
    m = _INDEX.match(name)
    return (m["base"], int(m["j"])) if m else (name, None)


def check_name(name: str, where: str = "sweep") -> None:
    """Raise :class:`BadInput` for a name that is no pair parameter (or a constant, or a bad index)."""
    if not isinstance(name, str):
        raise BadInput(f"{where}: parameter names must be strings, got {name!r}")
    base, j = split_name(name)
    if base in CONSTANTS:
        raise BadInput(f"{where}: '{name}' is a model constant of configs/wearer.yaml, not a pair parameter")
    known = _defaults("exo")
    if base not in known:
        close = [k for k in known if k.split(".")[-1] == base.split(".")[-1]]
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise BadInput(f"{where}: unknown parameter '{name}'{hint}")
    if j is not None:
        v = known[base]
        if not isinstance(v, list):
            raise BadInput(f"{where}: '{name}': {base} is one number, it has no index")
        if j >= len(v):
            raise BadInput(f"{where}: '{name}': index [{j}] out of range ({base} has {len(v)} entries)")


@dataclasses.dataclass(frozen=True, eq=False)
class Pair:
    """One controller/human pair: gains, tanks, refiner config (None: off) and the wearer."""

    gains: Gains
    tanks: TankParams
    refiner: RefinerConfig | None
    wearer: Wearer

    def refiner_key(self) -> tuple:
        """Pairs with equal keys can share one batched refiner (its weights are baked per instance)."""
        r = self.refiner
        return ("off",) if r is None else ("on", tuple(r.Q), tuple(r.R), float(r.w_s))


def resolve(assign: dict[str, Any], where: str = "sweep") -> dict[str, Any]:
    """Defaults (of ``controller.set``) with ``assign`` applied; indexed names patch one entry of a vector."""
    for k in assign:
        check_name(k, where)
    cs = assign.get("controller.set", "exo")
    if not isinstance(cs, str):
        raise BadInput(f"{where}: controller.set must be a gain-set name, got {cs!r}")
    vals = defaults(cs)
    for k in sorted(assign, key=lambda k: split_name(k)[1] is not None):  # whole vectors first, then [j] entries
        base, j = split_name(k)
        v = assign[k]
        if j is None:
            vals[base] = v
            continue
        cur = vals[base]
        cur = list(cur) if isinstance(cur, (list, tuple)) else [cur] * len(_defaults("exo")[base])
        cur[j] = v
        vals[base] = cur
    return vals


def _num(vals: dict, key: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
         allow_none: bool = False, where: str = "sweep") -> float:
    v = vals[key]
    if v is None and allow_none:
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise BadInput(f"{where}: {key} must be a finite number{' or null' if allow_none else ''}, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v <= lo)):
        raise BadInput(f"{where}: {key} must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and v > hi:
        raise BadInput(f"{where}: {key} must be <= {hi:g}, got {v!r}")
    return float(v)


def _vec(vals: dict, key: str, lo: float = 0.0, lo_open: bool = False, where: str = "sweep") -> np.ndarray:
    v = vals[key]
    try:
        a = np.broadcast_to(np.asarray(v, dtype=float), (NJ,)).copy()
    except (TypeError, ValueError):
        raise BadInput(f"{where}: {key} must be one number or {NJ} numbers, got {v!r}") from None
    if not np.all(np.isfinite(a)) or np.any(a < lo) or (lo_open and np.any(a <= lo)):
        raise BadInput(f"{where}: {key} must be finite and {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    return a


def _bool(vals: dict, key: str, where: str) -> bool:
    v = vals[key]
    if not isinstance(v, bool):
        raise BadInput(f"{where}: {key} must be true or false, got {v!r}")
    return v


def build_pair(assign: dict[str, Any], clips: Sequence[str], pair_index: int = 0, where: str = "sweep") -> Pair:
    """The :class:`Pair` of one assignment (defaults elsewhere). ``clips``: the motion table's clip names;
    ``motion.clip`` is a name or index of them, null → pair_index mod len(clips)."""
    vals = resolve(assign, where)
    gains = _base_gains(vals["controller.set"])
    bad = _plant_mismatch(vals["controller.set"])
    if bad:
        raise BadInput(f"{where}: {bad}")
    kw = {k: vals[f"controller.{k}"] for k in GAIN_FIELDS}
    try:
        gains = gains.replace(**kw)
    except (TypeError, ValueError) as e:
        raise BadInput(f"{where}: controller gains: {e}") from None
    tk = {}
    for t in ("torque", "observer"):
        d = {k: vals[f"tanks.{t}.{k}"] for k in TANK_FIELDS}
        tk[t] = tank_from_dict(d, f"{where}: tanks.{t}")
    tanks = TankParams(tk["torque"], tk["observer"], _bool(vals, "tanks.enabled", where))
    refiner = None
    if _bool(vals, "refiner.enabled", where):
        refiner = _refiner(*(_hashable(vals[f"refiner.{k}"]) for k in REFINER_FIELDS))
    c = model_constants()
    clip, nclips = vals["motion.clip"], len(clips)
    if clip is None:
        clip = pair_index % nclips
    elif isinstance(clip, str):
        if clip not in clips:
            raise BadInput(f"{where}: motion.clip {clip!r} is not a clip of the motion table ({', '.join(clips)})")
        clip = list(clips).index(clip)
    if isinstance(clip, bool) or not isinstance(clip, int) or not 0 <= clip < nclips:
        raise BadInput(f"{where}: motion.clip must be null, a clip name or an index in [0, {nclips}), got {clip!r}")
    n = lambda key, **k: _num(vals, key, where=where, **k)  # noqa: E731
    v = lambda key, **k: _vec(vals, key, where=where, **k)  # noqa: E731
    w = Wearer(
        body_mass_kg=n("wearer.body_mass_kg", lo=20.0, hi=250.0), height_m=n("wearer.height_m", lo=1.0, hi=2.3),
        stiffness=v("wearer.stiffness_nm_rad") * n("wearer.stiffness_scale", lo=0.0),
        damping=v("wearer.damping_nms_rad") * n("wearer.damping_scale", lo=0.0),
        delay_s=n("wearer.delay_s", lo=0.0, hi=0.5), reliance=n("wearer.reliance", lo=0.0, hi=1.0),
        cuff_k=v("cuff.stiffness_nm_rad", lo_open=True) * n("cuff.stiffness_scale", lo=0.0, lo_open=True),
        cuff_d=v("cuff.damping_nms_rad") * n("cuff.damping_scale", lo=0.0),
        assist_level=n("assist.level", lo=0.0, hi=2.0), latency_s=n("assist.latency_s", lo=0.0, hi=0.5),
        ramp_s=n("assist.ramp_s", lo=0.0), friction_scale=n("plant.friction_scale", lo=0.0, hi=5.0),
        col_time=n("disturbance.collision.time_s", lo=0.0, allow_none=True),
        col_dur=n("disturbance.collision.duration_s", lo=0.0, lo_open=True),
        col_torque=_vec(vals, "disturbance.collision.torque_nm", lo=-np.inf, where=where),
        rev_time=n("disturbance.reversal.time_s", lo=0.0, allow_none=True),
        fight_time=n("disturbance.fight.time_s", lo=0.0, allow_none=True),
        fight_amp=_vec(vals, "disturbance.fight.amplitude_rad", lo=-np.inf, where=where),
        fight_hz=n("disturbance.fight.frequency_hz", lo=0.0),
        clip=int(clip), ref_mass_kg=c["ref_mass_kg"], ref_height_m=c["ref_height_m"],
    )
    return Pair(gains, tanks, refiner, w)


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


@functools.lru_cache(maxsize=256)
def _refiner(Q: Any, R: Any, w_s: Any) -> RefinerConfig:
    return RefinerConfig.load(Q=list(Q) if isinstance(Q, tuple) else Q, R=list(R) if isinstance(R, tuple) else R,
                              w_s=w_s)


def gain_violations(g: Gains, tanks: TankParams | None = None, dt: float | None = None) -> list[str]:
    """The violated gain conditions of ``g`` (and tank conditions of ``tanks`` at the control period ``dt``,
    default :func:`control_dt`; a plan passes it once instead of parsing the config per pair) as
    'name (margin m)' strings (empty: all hold)."""
    conds = conditions.evaluate(g)
    if tanks is not None:
        conds += conditions.evaluate_tanks(tanks, control_dt() if dt is None else dt)
    return [f"{c.name} (margin {c.margin:.4g})" for c in conds if not c.ok]
