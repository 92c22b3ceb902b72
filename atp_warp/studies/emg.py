"""The paper's EMG study (fig:EMG) in simulation: does ATP assistance lower muscle activation?

``python -m atp_warp.studies.emg --out DIR`` runs the five tasks (:mod:`.emg_tasks`) under the four conditions
(:mod:`.wearer`: no exoskeleton, gravity compensation, open-loop τ_r, ATP) with the assistance fraction of the
paper (30 % of τ_d for a 70 kg wearer, proportional otherwise), measures the EMG proxy (:mod:`.emg_proxy`:
mean muscle activation of BB, TB, DELT in %MVC) and writes (atomically)

* ``DIR/emg.json`` — per task, muscle group and condition the %MVC levels and the paired % change against no
  exoskeleton (mean, std, min, max, n over seeds × repetitions, and per trial), beside the paper's numbers;
  tracking RMSE and the delivered torque per condition; every trial;
* ``DIR/emg.png`` — a bar plot like the paper's fig:EMG (%MVC per muscle and condition, one panel per task).

The table is also printed. Parameters: ``configs/emg.yaml``; method and numbers: ``docs/emg.md``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput, atomic_write, file_sha256, load_config, load_yaml, repo_relative

from .emg_proxy import EMGProxy, level_summary, pct_change, trial_levels
from .emg_tasks import make_trial, parse_protocol, parse_tasks
from .wearer import CONDITIONS

COLORS = {"no_exo": "0.55", "gravity": "tab:blue", "open_loop": "tab:orange", "atp": "tab:red"}
LABELS = {"no_exo": "no exo", "gravity": "gravity comp.", "open_loop": "open loop", "atp": "ATP"}


# ------------------------------------------------------------------------------------------ config
def assistance_fraction(cfg: dict) -> float:
    """α = fraction_at_reference · wearer_mass / reference_mass (paper: 30 % of τ_d at 70 kg, proportional;
    :func:`~atp_warp.sweep.wearer.body_weight_gain`, reference mass from configs/wearer.yaml)."""
    from atp_warp.sweep.wearer import body_weight_gain, model_constants

    a = cfg.get("assistance", {}) or {}
    if "reference_mass_kg" in a:
        raise BadInput("emg config: assistance.reference_mass_kg is configs/wearer.yaml's assist.reference_mass_kg "
                       "(one reference arm for the study and the sweeps); remove it here")
    try:
        frac, mass = (float(a.get(k, d)) for k, d in (("fraction_at_reference", 0.3), ("wearer_mass_kg", 70.0)))
    except (TypeError, ValueError) as e:
        raise BadInput(f"emg config: assistance: {e}") from None
    if not (0 <= frac <= 1 and 20 <= mass <= 200):
        raise BadInput("emg config: assistance needs 0 <= fraction_at_reference <= 1, wearer_mass_kg in [20, 200]")
    return body_weight_gain(frac, mass, model_constants()["ref_mass_kg"])


# ------------------------------------------------------------------------------------------ the study's premise
SUPPORT_MIN_DROP = 0.02  # carrying α of the arm's weight must lower the static holds' summed activation by > 2 %


DROP_MIN_PCT = 2.0  # drops_kept: a change counts as a drop below -2 % (4 paired trials: smaller is noise)


def all_tasks(cfg: dict) -> list:
    """Every task (TaskSpec) of an EMG config, in its order, parsed as the study parses them."""
    return parse_tasks(cfg, (cfg.get("emg", {}) or {}).get("groups", {}))


def task_keys(cfg: dict) -> list[str]:
    """Every task key of an EMG config, in its order."""
    return [t.key for t in all_tasks(cfg)]


def static_tasks(cfg: dict) -> list:
    """The static tasks (TaskSpec, with their poses) of an EMG config."""
    return [t for t in all_tasks(cfg) if t.kind == "static"]


def select_tasks(cfg: dict, csv: str | None, flag: str = "--tasks") -> list[str] | None:
    """The task keys of a comma-separated ``csv`` (None: None, i.e. all), each a task of ``cfg``; BadInput naming
    ``flag`` for an unknown or empty pick."""
    pick = _csv(csv)
    if pick is None:
        return None
    known = task_keys(cfg)
    bad = [k for k in pick if k not in known]
    if bad or not pick:
        raise BadInput(f"{flag}: unknown task {bad[0] if bad else '(none)'!r} (tasks: {', '.join(known)})")
    return pick


def assisted_conditions(cfg: dict) -> set:
    """The conditions whose torque the study scales by its assistance fraction (``assistance.applies_to``)."""
    return set((cfg.get("assistance", {}) or {}).get("applies_to", ["gravity", "open_loop", "atp"]))


def condition_alpha(cfg: dict, condition: str) -> float:
    """The fraction of the pipeline's torque the exo delivers under ``condition``: the study's assistance fraction
    where :func:`assisted_conditions` names it, else 1."""
    return assistance_fraction(cfg) if condition in assisted_conditions(cfg) else 1.0


def study_assistance(cfg: dict, policy):
    """The :class:`~atp_warp.studies.wearer.Assistance` of a study config around ``policy`` (a NumpyPolicy): its
    pipeline config and guidance."""
    from .wearer import Assistance

    exo = cfg.get("exo", {}) or {}
    return Assistance(load_config(str(exo.get("pipeline_config", "pipeline"))), policy, bool(exo.get("guidance", True)))


def static_sum_activation(pose, alpha: float, policy_path=None, seconds: float = 3.0, skip_s: float = 1.0) -> float:
    """Mean summed activation (24 muscles) of a policy (default: the study's wearer) holding ``pose`` [4], with a
    fraction ``alpha`` of the MyoArm gravity load carried through the cuff-force map (ideal delivery: no
    exoskeleton dynamics), after ``skip_s`` of ``seconds`` (:func:`static_hold`)."""
    return static_hold(pose, alpha, policy_path, seconds, skip_s)[0]


def static_hold(pose, alpha: float, policy_path=None, seconds: float = 3.0, skip_s: float = 1.0):
    """(mean summed activation, mean q_h [4]) of :func:`static_sum_activation`'s hold."""
    from atp_warp.control.torque_ref import NumpyPolicy
    from atp_warp.sim.exo.gravity import MyoArmGravity
    from atp_warp.tasks.policy_io import load_policy

    from .wearer import Wearer

    w = Wearer(NumpyPolicy(load_policy(wearer_policy(load_config("emg")) if policy_path is None else policy_path)))
    grav = MyoArmGravity()
    pose = np.asarray(pose, float)
    w.reset(pose)
    n, k0 = round(seconds / w.cfg.control_dt), round(skip_s / w.cfg.control_dt)
    total, held = [], []
    for k in range(n):
        w.act(pose, np.zeros(4))
        for _ in range(w.cfg.nsubsteps):
            w.physics_step(alpha * grav.torque_h(w.q_h) if alpha else None)
        if k >= k0:
            total.append(w.d.act.sum())
            held.append(w.q_h)
    return float(np.mean(total)), np.mean(held, axis=0)


def support_premise(policy_path=None, tasks: list[str] | None = None, cfg: dict | None = None) -> dict:
    """The study's premise for a wearer policy (default: ``cfg``'s wearer): per static task of ``cfg`` (default configs/emg.yaml; ``tasks``: a subset
    of their keys) {none, supported, change} of the summed activation without and with the study's assistance
    fraction of the weight carried. It holds where every change < -SUPPORT_MIN_DROP."""
    cfg = load_config("emg") if cfg is None else cfg
    policy_path = wearer_policy(cfg) if policy_path is None else policy_path
    alpha = assistance_fraction(cfg)
    static = {t.key: t for t in static_tasks(cfg)}
    if isinstance(tasks, str):
        raise BadInput(f"support premise: tasks is a list of task keys, not the string {tasks!r}")
    keys = list(static) if tasks is None else list(tasks)
    if not keys:
        raise BadInput("support premise: no tasks given" if tasks is not None else "support premise: no static task in the config")
    unknown = [k for k in keys if k not in static]
    if unknown:
        raise BadInput(f"support premise: no static task {unknown[0]!r}")
    out = {}
    for k in keys:
        pose = static[k].pose
        none, sup = static_sum_activation(pose, 0.0, policy_path), static_sum_activation(pose, alpha, policy_path)
        out[k] = {"none": none, "supported": sup, "change": sup / none - 1.0}
    return out


def premise_holds(premise: dict) -> bool:
    """True where carrying the weight lowered every static task's summed activation by more than SUPPORT_MIN_DROP."""
    return bool(premise) and all(r["change"] < -SUPPORT_MIN_DROP for r in premise.values())


def primary_changes(policy_path=None, tasks: list[str] | None = None, cfg: dict | None = None,
                    condition: str = "atp", wearer_policy_path=None) -> dict:
    """The study's result for one torque source (the config's wearer unless ``wearer_policy_path``): per task of ``cfg`` (default configs/emg.yaml; ``tasks``: a subset of its
    keys) {primary group: mean paired % change of ``condition`` against no exo, None where fewer than half of the
    pairs are above the floor}, over the config's seeds and repetitions (the starred rows of ``python -m
    atp_warp.studies.emg --conditions CONDITION``, which prints a mean over fewer pairs with "nK")."""
    from types import SimpleNamespace

    cfg = load_config("emg") if cfg is None else cfg
    if isinstance(tasks, str):
        raise BadInput(f"primary changes: tasks is a list of task keys, not the string {tasks!r}")
    pick = SimpleNamespace(tasks=None if tasks is None else ",".join(tasks), conditions=condition, seeds=None,
                           repetitions=None)
    specs, conds, _, _, trials = plan(cfg, pick)
    rows, meta = run_study(cfg, specs, conds, trials, policy_path, progress=False,
                           wearer_policy_path=wearer_policy_path)
    summary, _ = summarise(rows, specs, conds, meta["proxy"], {})

    def mean(pc: dict):
        return pc["mean"] if 2 * pc["n"] >= len(pc["per_trial"]) > 0 else None

    return {t.key: {g: mean(summary[t.key]["pct_change_vs_no_exo"][condition][g]) for g in t.primary} for t in specs}


def drops_kept(candidate: dict, baseline: dict, tasks: list[str] | None = None) -> bool | None:
    """True where every (task, primary group) whose activation the baseline's condition lowered (mean change below
    -DROP_MIN_PCT) is lowered below -DROP_MIN_PCT by the candidate's too; a group the candidate leaves below the
    floor (None) does not keep the drop. None where the baseline has no such drop, a task is missing from either,
    or (``tasks`` given) either result does not cover exactly those tasks (a partial study decides nothing)."""
    if tasks is not None and not (set(candidate) == set(baseline) == set(tasks)):
        return None
    pairs = [(t, g) for t, gs in baseline.items() for g, v in gs.items() if v is not None and v < -DROP_MIN_PCT]
    if not pairs or any(t not in candidate or g not in candidate[t] for t, g in pairs):
        return None
    return all(candidate[t][g] is not None and candidate[t][g] < -DROP_MIN_PCT for t, g in pairs)


def _csv(s: str | None, kind=str) -> list | None:
    if s is None:
        return None
    try:
        return [kind(x.strip()) for x in s.split(",") if x.strip()]
    except ValueError:
        raise BadInput(f"cannot parse {s!r} as a comma-separated list of {kind.__name__}") from None


def wearer_policy(cfg: dict, override=None) -> Path:
    """The simulated wearer's muscle controller: ``override`` (the CLI's --wearer-policy) or the config's
    ``wearer_policy`` (relative to the repository root); BadInput if the file is missing."""
    from atp_warp.config import ROOT

    if override is not None and not str(override):
        raise BadInput("--wearer-policy: empty path")
    raw = override if override is not None else cfg.get("wearer_policy")
    if not raw:
        raise BadInput("emg config: wearer_policy (the simulated wearer's muscle controller) is missing")
    p = Path(raw)
    p = p if p.is_absolute() or override is not None else ROOT / p
    if not p.is_file():
        raise BadInput(f"{p}: wearer policy file not found")
    return p


def load_study_config(name_or_path: str) -> dict:
    p = Path(name_or_path)
    return load_yaml(p) if p.suffix in (".yaml", ".yml") or p.is_file() else load_config(name_or_path)


def plan(cfg: dict, args) -> tuple[list, list, tuple, int, list]:
    """(tasks, conditions, seeds, repetitions, trials) from the config and the CLI overrides; BadInput if wrong."""
    tasks = all_tasks(cfg)
    proto = parse_protocol(cfg)
    pick = select_tasks(cfg, args.tasks)
    if pick is not None:
        tasks = [t for t in tasks if t.key in pick]
    conds = _csv(args.conditions) or list(cfg.get("conditions", CONDITIONS))
    bad = [c for c in conds if c not in CONDITIONS]
    if bad:
        raise BadInput(f"conditions: unknown condition {bad[0]!r} (conditions: {', '.join(CONDITIONS)})")
    if "no_exo" not in conds:
        conds = ["no_exo"] + conds  # the reference of every % change
    conds = [c for c in CONDITIONS if c in conds]
    seeds = tuple(_csv(args.seeds, int)) if args.seeds is not None else proto.seeds
    reps = proto.repetitions if args.repetitions is None else int(args.repetitions)
    if not seeds or reps < 1 or reps > 100 or len(seeds) > 100:
        raise BadInput("need 1..100 seeds and 1..100 repetitions")
    trials = [make_trial(t, proto, s, r, 100.0) for t in tasks for s in seeds for r in range(reps)]
    return tasks, conds, seeds, reps, trials


# ------------------------------------------------------------------------------------------ run
def run_study(cfg: dict, tasks, conds, trials, policy_path=None, progress: bool = True,
              wearer_policy_path=None) -> tuple[list, dict]:
    """Every trial under every condition; returns (rows, meta). A row: task, seed, rep, condition, levels, …

    ``policy_path`` is the torque source (the pipeline's τ_h, default the shipped policy); ``wearer_policy_path``
    the simulated wearer's muscle controller (default: the config's, :func:`wearer_policy`)."""
    import torch
    from tqdm import tqdm

    from atp_warp.control.torque_ref import NumpyPolicy, single_thread_blas
    from atp_warp.sim import myoarm
    from atp_warp.tasks.imitation import TaskConfig
    from atp_warp.tasks.policy_io import load_policy

    from .wearer import Wearer, run_trial

    torch.set_num_threads(1)
    single_thread_blas()
    task_cfg = TaskConfig.from_yaml()
    policy = NumpyPolicy(load_policy(policy_path))
    info = myoarm.info()
    wearer = Wearer(NumpyPolicy(load_policy(wearer_policy(cfg, wearer_policy_path))), task_cfg)
    proxy = EMGProxy.from_config(cfg.get("emg", {}) or {}, info.muscle_names, wearer.m.actuator_gainprm[:, 2].copy())
    alpha = assistance_fraction(cfg)
    assist = study_assistance(cfg, policy)  # sources, scorer, predictor: built once
    from atp_warp.control.exo_loop import SimulatedImu
    from atp_warp.control.torque_ref import qd_window_s

    alphas = {c: condition_alpha(cfg, c) for c in conds}
    rows = []
    total = len(trials) * len(conds)
    bar = tqdm(total=total, disable=not progress, file=sys.stderr, unit="trial", dynamic_ncols=True)
    sim_s, t_start = 0.0, time.perf_counter()
    for tr in trials:
        for c in conds:
            bar.set_description(f"{tr.task} s{tr.seed} r{tr.rep} {c}")
            log = run_trial(c, wearer, tr.clip, assist, alphas[c], imu_seed=trial_imu_seed(tr))
            sig = log.act if proxy.signal == "act" else log.ctrl
            sel = (log.t >= tr.window_s[0] - 1e-9) & (log.t <= tr.window_s[1] + 1e-9)
            lv = trial_levels(proxy, sig, log.t, tr.window_s)
            err = log.q_h[sel] - log.q_ref[sel]
            rows.append({"task": tr.task, "seed": tr.seed, "rep": tr.rep, "condition": c,
                         "levels_mvc_pct": dict(zip(proxy.groups, map(float, lv))),
                         "all_muscles_mvc_pct": float(100.0 * sig[sel].mean() / proxy.mvc),
                         "rmse_rad": float(np.sqrt((err**2).mean())),
                         "rmse_per_joint_rad": np.sqrt((err**2).mean(0)).tolist(),
                         "assist_tau_h_nm": log.tau_h[sel].mean(0).tolist(),
                         "window_s": list(tr.window_s)})
            sim_s += float(log.t[-1])
            bar.update(1)
    bar.close()
    meta = {"assistance_fraction": alpha, "assistance_applies_to": sorted(assisted_conditions(cfg) & set(conds)),
            "sim_s": sim_s, "wall_s": time.perf_counter() - t_start, "proxy": proxy,
            "scorer": getattr(assist.scorer, "name", None), "predictor": getattr(assist.predictor, "name", None),
            "imu_noise_rad": SimulatedImu(assist.pipeline_cfg).sigma,
            "qd_window_s": qd_window_s(assist.pipeline_cfg.get("qd_window_s"))}  # as Assistance.source reads it
    return rows, meta


def trial_imu_seed(trial) -> int:
    """The simulated IMU noise's seed of one trial: its own per (seed, task, repetition), the same in every
    condition (paired trials see the same noise)."""
    import zlib

    return int(np.random.SeedSequence([trial.seed, trial.rep, zlib.crc32(trial.task.encode())]).generate_state(1)[0])


# ------------------------------------------------------------------------------------------ tables
def _pick(rows, task, cond):
    return sorted((r for r in rows if r["task"] == task and r["condition"] == cond), key=lambda r: (r["seed"], r["rep"]))


def summarise(rows: list, tasks, conds, proxy: EMGProxy, paper: dict) -> tuple[dict, list]:
    """Per task: levels and paired % changes per group and condition; the paper comparison rows."""
    out, comp = {}, []
    for t in tasks:
        base = _pick(rows, t.key, "no_exo")
        res = {"label": t.label, "kind": t.kind, "primary": list(t.primary), "levels_mvc_pct": {},
               "pct_change_vs_no_exo": {}, "all_muscles": {}, "tracking_rmse_rad": {}, "assist_tau_h_nm": {}}
        for c in conds:
            rs = _pick(rows, t.key, c)
            res["levels_mvc_pct"][c] = {g: level_summary([r["levels_mvc_pct"][g] for r in rs]) for g in proxy.groups}
            allm = np.array([r["all_muscles_mvc_pct"] for r in rs])
            res["all_muscles"][c] = {"mvc_pct": level_summary(allm)}
            res["tracking_rmse_rad"][c] = level_summary([r["rmse_rad"] for r in rs])
            res["assist_tau_h_nm"][c] = np.mean([r["assist_tau_h_nm"] for r in rs], axis=0).tolist()
            if c != "no_exo":
                res["pct_change_vs_no_exo"][c] = {
                    g: pct_change([r["levels_mvc_pct"][g] for r in rs], [r["levels_mvc_pct"][g] for r in base],
                                  proxy.floor_pct) for g in proxy.groups}
                res["all_muscles"][c]["pct_change_vs_no_exo"] = pct_change(
                    allm, [r["all_muscles_mvc_pct"] for r in base], 0.0)
        out[t.key] = res
        for g, p in (paper.get(t.key, {}) or {}).items():
            row = {"task": t.key, "muscle": g, "paper_atp_pct": float(p)}
            for c in conds:
                if c == "no_exo":
                    row["sim_no_exo_mvc_pct"] = res["levels_mvc_pct"]["no_exo"][g]["mean"] if g in proxy.groups else None
                    continue
                pc = res["pct_change_vs_no_exo"][c].get(g) if g in proxy.groups else None
                row[f"sim_{c}_pct_mean"] = pc["mean"] if pc else None
                row[f"sim_{c}_pct_std"] = pc["std"] if pc else None
                row[f"sim_{c}_n"] = pc["n"] if pc else 0
            comp.append(row)
    return out, comp


def _fmt(x, sd=None, signed=False) -> str:
    if x is None:
        return "n/a"
    s = f"{x:+.1f}" if signed else f"{x:.1f}"
    return s + (f"±{sd:.1f}" if sd is not None else "")


def _n(n: int, n_all: int) -> str:
    return "" if n == n_all or n == 0 else f" n{n}"


def format_table(summary: dict, conds: list, paper: dict, groups) -> str:
    """Printed table: %MVC without exo, then Δ% per assisted condition (mean ± std over trials), paper's ATP."""
    assisted = [c for c in conds if c != "no_exo"]
    head = f"{'task':7s} {'muscle':6s} {'no exo %MVC':>13s} " + " ".join(f"{LABELS[c] + ' Δ%':>18s}" for c in assisted) \
        + f" {'paper ATP Δ%':>13s}"
    lines = [head, "-" * len(head)]
    for key, res in summary.items():
        for g in list(groups) + ["all24"]:
            if g == "all24":
                lv = res["all_muscles"]["no_exo"]["mvc_pct"]
                ch = {c: res["all_muscles"][c]["pct_change_vs_no_exo"] for c in assisted}
            else:
                lv = res["levels_mvc_pct"]["no_exo"][g]
                ch = {c: res["pct_change_vs_no_exo"][c][g] for c in assisted}
            mark = "*" if g in res["primary"] else " "
            n_all = lv["n"]
            p = (paper.get(key, {}) or {}).get(g)
            lines.append(f"{key:7s} {g + mark:6s} {_fmt(lv['mean'], lv['std']):>13s} "
                         + " ".join(f"{_fmt(ch[c]['mean'], ch[c]['std'], True) + _n(ch[c]['n'], n_all):>18s}"
                                    for c in assisted)
                         + f" {(f'{p:+d}' if p is not None else ''):>13s}")
    lines.append("* primary muscle of the task; all24 = mean activation of all 24 muscles; Δ% mean±std over paired "
                 "trials (seeds × repetitions); nK = only K pairs above the no-exo floor; n/a = none")
    return "\n".join(lines)


def plot(summary: dict, conds: list, paper: dict, groups, title: str = "") -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(summary)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n + 0.6, 3.6), squeeze=False)
    w = 0.8 / len(conds)
    for ax, (key, res) in zip(axes[0], summary.items()):
        x = np.arange(len(groups))
        for i, c in enumerate(conds):
            m = [res["levels_mvc_pct"][c][g]["mean"] for g in groups]
            s = [res["levels_mvc_pct"][c][g]["std"] for g in groups]
            ax.bar(x + (i - (len(conds) - 1) / 2) * w, m, w, yerr=s, color=COLORS[c], label=LABELS[c], capsize=2)
        for j, g in enumerate(groups):
            if "atp" in conds and g in (paper.get(key, {}) or {}):
                pc = res["pct_change_vs_no_exo"]["atp"][g]["mean"]
                top = max(res["levels_mvc_pct"][c][g]["mean"] + res["levels_mvc_pct"][c][g]["std"] for c in conds)
                ax.annotate(f"sim {_fmt(pc, None, True)}%\npaper {paper[key][g]:+d}%", (x[j], top),
                            ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, [g + ("*" if g in res["primary"] else "") for g in groups])
        ax.set_title(f"{key}: {res['label']}", fontsize=8)
        top = max(res["levels_mvc_pct"][c][g]["mean"] + res["levels_mvc_pct"][c][g]["std"] for c in conds for g in groups)
        ax.set_ylim(0, 1.35 * top if top > 0 else 1.0)
    axes[0][0].set_ylabel("EMG proxy: mean activation [%MVC]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(conds), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return buf.getvalue()


# ------------------------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m atp_warp.studies.emg",
                description="The paper's EMG study in simulation: MyoArm-24 muscle activation (BB, TB, DELT) on five "
                            "tasks under no exo / gravity compensation / open-loop / ATP; writes emg.json and emg.png.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", default="emg", help="config name under configs/ or a YAML path (default emg)")
    p.add_argument("--policy", default=None,
                   help="the policy under study: the pipeline's tau_h source (default: assets/policy/policy.pt)")
    p.add_argument("--wearer-policy", default=None,
                   help="the simulated wearer's muscle controller (default: the config's wearer_policy)")
    p.add_argument("--tasks", default=None, help="comma-separated subset, e.g. task1,task4 (default: all)")
    p.add_argument("--conditions", default=None, help="comma-separated subset of no_exo,gravity,open_loop,atp "
                                                      "(no_exo is always run)")
    p.add_argument("--seeds", default=None, help="comma-separated seeds (default: the config's)")
    p.add_argument("--repetitions", type=int, default=None, help="trials per task, condition and seed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _provenance(policy_path: str) -> dict:
    """sha256 of the policy file and the git commit (with a dirty flag) of the checkout."""
    import subprocess

    from atp_warp.config import ROOT

    out = {"policy_sha256": file_sha256(policy_path)}
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=False, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               check=False, capture_output=True, text=True, timeout=10).stdout.strip()
        out["git"] = head + ("-dirty" if dirty else "") if head else None
    except (OSError, subprocess.SubprocessError):
        out["git"] = None
    return out


def _machine() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({platform.machine()}, {platform.system()})"
    except OSError:
        pass
    return platform.platform()


@guarded
def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    cfg = load_study_config(a.config)
    tasks, conds, seeds, reps, trials = plan(cfg, a)
    wearer_path = wearer_policy(cfg, a.wearer_policy)  # checked before any trial runs
    paper = cfg.get("paper_atp_pct", {}) or {}
    rows, meta = run_study(cfg, tasks, conds, trials, a.policy, progress=not a.no_progress,
                           wearer_policy_path=wearer_path)
    proxy = meta.pop("proxy")
    summary, comp = summarise(rows, tasks, conds, proxy, paper)
    from atp_warp.tasks.policy_io import SHIPPED_POLICY

    result = {
        "study": "emg (paper fig:EMG) in simulation",
        "date": _dt.datetime.now().isoformat(timespec="seconds"), "machine": _machine(),
        "config": a.config, "policy": repo_relative(a.policy or SHIPPED_POLICY), **_provenance(str(a.policy or SHIPPED_POLICY)),
        "wearer_policy": repo_relative(wearer_path), "wearer_policy_sha256": file_sha256(wearer_path),
        "conditions": conds, "seeds": list(seeds), "repetitions": reps,
        **meta,
        "method": {"signal": proxy.signal, "groups": dict(zip(proxy.groups, ((cfg.get("emg") or {}).get("groups") or {}).values())),
                   "group_signal": "weighted mean of the group's muscle activations (weighting "
                                   f"{(cfg.get('emg') or {}).get('weighting', 'equal')}), time mean over the trial's window",
                   "normalisation": f"%MVC = 100 * level / mvc, mvc = {proxy.mvc} (full activation)",
                   "pct_change": "paired per (seed, repetition): 100 (level_cond / level_no_exo - 1); "
                                 f"null when level_no_exo < {proxy.floor_pct} %MVC"},
        "tasks": summary,
        "paper_comparison": comp,
        "trials": rows,
    }
    out = Path(a.out)
    groups = list(proxy.groups)
    table = format_table(summary, conds, paper, groups)
    title = f"EMG proxy, {Path(result['policy']).name}, α = {meta['assistance_fraction']:.2f}, " \
            f"{len(seeds)} seed(s) × {reps} rep(s)"
    atomic_write(out / "emg.png", plot(summary, conds, paper, groups, title))
    atomic_write(out / "emg.json", json.dumps(result, indent=1) + "\n")
    print(table)
    print(f"simulated {meta['sim_s']:.0f} s in {meta['wall_s']:.0f} s wall; wrote {out / 'emg.json'} and {out / 'emg.png'}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
