"""Train the anomaly score f_a and the intention predictor; report AUROC and RMSE as JSON.

    python -m atp_warp.control.anomaly.train --out assets        # → assets/anomaly/, assets/intention/

Steps (CPU, one thread; 5.0 min from scratch on the 2-core dev box when quiet, 2026-12-13; up to ~17 min while 4
other jobs load it; docs/anomaly.md):

1. Data (``data.generator``): ``pipeline`` (default, :mod:`.loop_data`) — the ATP pipeline's own closed loop:
   normal segments of the ``synthetic:train`` clips at 0.5×/1×/1.5× speed and still holds (6.1 min of motion,
   2.0 min wall), held-out segments, collision and reversal episodes on the held-out clips, singularity episodes
   (1.5 min together), the exo poses of the training clips for the pose term (4 s);
   ``transparent`` (:mod:`.data`) — the batched stand-in law, used by the intention predictor.
2. Anomaly model (:mod:`.model`): both DDPM terms trained on normal training windows only (4000 steps, 1.3 min);
   each error term is calibrated by its ``reference_quantile`` on normal training windows; AUROC of held-out
   normal windows against the anomalous windows of each scenario. Exported to ``OUT/anomaly/anomaly.pt``
   (TorchScript, checked equal to the eager model) with ``OUT/anomaly/metrics.json``.
3. Intention predictor (:mod:`atp_warp.control.intention`): trained on the transparent-mode training recordings,
   RMSE on the held-out recordings beside the constant-velocity baseline; ``OUT/intention/intention.pt`` +
   ``metrics.json``. ``--only anomaly`` skips it.

``--cache DIR`` keeps the simulated recordings (npz) between runs. ``--evaluate MODEL`` trains nothing and scores
an existing model (step 2's evaluation) on the recordings of the policy shipped now, e.g. the shipped model after
a new policy. Bad input ⇒ one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from atp_warp.cli import Parser, positive_int
from atp_warp.config import BadInput, atomic_write, load_config, repo_relative

from . import data as D
from .model import AnomalyModel, ModelConfig, auroc, load_script, save_script

SCENARIOS = ("collision", "reversal", "singularity")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def build_recordings(dcfg: D.DataConfig, cache: str | None = None, log=_log,
                     names: tuple[str, ...] | None = None) -> dict[str, D.Recording]:
    """{'train', 'heldout', 'collision', 'reversal', 'singularity'} recordings of ``dcfg.generator`` (loaded
    from / saved to ``cache`` as ``<generator>_<name>.npz``)."""
    if dcfg.generator == "pipeline":
        from . import loop_data as L

        makers = {
            "train": lambda: L.normal_loop_recording(dcfg.motions_train, dcfg, log=log),
            "heldout": lambda: L.normal_loop_recording(dcfg.motions_heldout, dcfg, heldout=True, log=log),
            "collision": lambda: L.collision_loop_recording(dcfg.motions_heldout, dcfg, log=log),
            "reversal": lambda: L.collision_loop_recording(dcfg.motions_heldout, dcfg, obstacle=False, log=log),
            "singularity": lambda: L.singularity_loop_recording(dcfg, log=log),
            "poses": lambda: L.library_poses(dcfg.motions_train, dcfg),
        }
    else:
        makers = {
            "train": lambda: D.normal_recording(dcfg.motions_train, dcfg, 0, dcfg.train_speeds),
            "heldout": lambda: D.normal_recording(dcfg.motions_heldout, dcfg, 1),
            "collision": lambda: D.collision_recording(dcfg.motions_heldout, dcfg),
            "reversal": lambda: D.collision_recording(dcfg.motions_heldout, dcfg, obstacle=False),
            "singularity": lambda: D.singularity_recording(dcfg),
        }
    out = {}
    for name in (tuple(makers) if names is None else names):
        make = makers[name]
        path = Path(cache) / f"{dcfg.generator}_{name}.npz" if cache else None
        if path is not None and path.is_file():
            z = np.load(path)
            out[name] = D.Recording(z["x"], z["length"], z["label"], z["valid"])
            continue
        t = time.perf_counter()
        out[name] = make()
        log(f"data {dcfg.generator} {name}: {out[name].x.shape[0]} episodes, {int(out[name].length.sum())} samples "
            f"({time.perf_counter() - t:.0f} s)")
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            r = out[name]
            np.savez(path, x=r.x, length=r.length, label=r.label, valid=r.valid)
    return out


def train_anomaly(mcfg: ModelConfig, tcfg: dict, train_w: np.ndarray, steps: int | None = None,
                  log=_log, poses: np.ndarray | None = None) -> AnomalyModel:
    """Fit both denoisers on normal windows [M, W, 21] and calibrate the score (``reference_quantile``).

    ``poses`` [P, 5]: normal exo poses for the pose term (default: the windows' newest samples), jittered by
    ``pose_jitter_rad`` (the cuff deflection between the wearer's pose and the exo's) during training and used
    for its calibration."""
    torch.manual_seed(int(tcfg.get("seed", 0)))
    X = torch.from_numpy(np.ascontiguousarray(train_w, np.float32))
    P = X[:, -1, :5] if poses is None else torch.from_numpy(np.ascontiguousarray(poses[:, :5], np.float32))
    model = AnomalyModel(mcfg)
    model.set_normalisation(X[torch.randperm(len(X), generator=torch.Generator().manual_seed(0))[:50000]], P)
    steps = int(tcfg.get("steps", 4000) if steps is None else steps)
    batch, lr = int(tcfg.get("batch", 256)), float(tcfg.get("lr", 2e-3))
    jitter = float(tcfg.get("pose_jitter_rad", 0.0))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=float(tcfg.get("weight_decay", 1e-5)))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(steps, 1), pct_start=0.05)
    g = torch.Generator().manual_seed(int(tcfg.get("seed", 0)))
    T = mcfg.diffusion_steps
    t0 = time.perf_counter()
    model.train()
    pb = int(tcfg.get("pose_batch", 4 * batch))
    for it in range(steps):
        idx, idx_p = torch.randint(len(X), (batch,), generator=g), torch.randint(len(P), (pb,), generator=g)
        t_w, t_p = torch.randint(1, T + 1, (batch,), generator=g), torch.randint(1, T + 1, (pb,), generator=g)
        zw, _ = model.inputs(X[idx])
        q = P[idx_p] + jitter * torch.randn(pb, 5, generator=g)
        loss = (model.win.loss(zw, t_w, torch.randn(batch, model.win.dim, generator=g))
                + model.pose.loss(model.pose_z(q), t_p, torch.randn(pb, model.pose.dim, generator=g)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if log is not None and (it % 1000 == 0 or it == steps - 1):
            log(f"anomaly step {it} loss {loss.item():.4f} ({time.perf_counter() - t0:.0f} s)")
    model.eval()
    sub = X[torch.randperm(len(X), generator=g)[:20000]]
    rw, _ = raw_terms(model, sub)
    with torch.no_grad():
        ps = P[torch.randperm(len(P), generator=g)[:20000]]
        rp = torch.cat([model.pose.raw(model.pose_z(ps[i:i + 4096])) for i in range(0, len(ps), 4096)]).numpy()
    q = mcfg.reference_quantile
    model.win.ref.fill_(float(np.quantile(rw, q)))
    model.pose.ref.fill_(float(np.quantile(rp, q)))
    return model


def raw_terms(model: torch.nn.Module, w, batch: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """Uncalibrated (window, pose) errors of windows [M, W, 21], batched, no grad."""
    X = torch.as_tensor(np.asarray(w, np.float32))
    with torch.no_grad():
        parts = [model.raw_terms(X[i:i + batch]) for i in range(0, len(X), batch)]
    return torch.cat([p[0] for p in parts]).numpy(), torch.cat([p[1] for p in parts]).numpy()


def scores(model: torch.nn.Module, w, batch: int = 2048, error: bool = False) -> np.ndarray:
    """s [M] (or, ``error``, the calibrated error e [M]) of windows [M, W, 21] (eager or TorchScript model)."""
    X = torch.as_tensor(np.asarray(w, np.float32))
    f = model.error if error else model
    with torch.no_grad():
        return torch.cat([f(X[i:i + batch]) for i in range(0, len(X), batch)]).numpy()


def evaluate_anomaly(model: torch.nn.Module, recs: dict[str, D.Recording], window: int, stride: int = 5) -> dict:
    """AUROC of held-out normal windows vs each scenario's anomalous windows, quantiles of the calibrated error e
    and of the score s (N m), counts; and the same quantiles on the normal training windows."""
    def q(x, p):
        return np.quantile(x, p).round(4).tolist()

    out = {}
    for name in ("train", "heldout"):
        r = recs[name]
        w = D.windows(r, D.window_ends(r, window, stride), window)
        e, s = scores(model, w, error=True), scores(model, w)
        out[f"normal_{name}"] = {"windows": int(len(e)), "e_quantiles_50_90_99": q(e, [0.5, 0.9, 0.99]),
                                 "s_quantiles_50_90_99": q(s, [0.5, 0.9, 0.99])}
        if name == "heldout":
            normal = e
    for name in SCENARIOS:
        if name not in recs:
            continue
        r = recs[name]
        w = D.windows(r, D.window_ends(r, window, 1, anomalous=True), window)
        e, s = scores(model, w, error=True), scores(model, w)
        out[name] = {"auroc": round(auroc(normal, e), 4), "windows": int(len(e)),
                     "e_quantiles_10_50_90": q(e, [0.1, 0.5, 0.9]), "s_quantiles_10_50_90": q(s, [0.1, 0.5, 0.9])}
    return out


def eval_stride(cfg: dict) -> int:
    """Held-out normal windows every this many samples (configs/anomaly.yaml's ``train.eval_stride``)."""
    return int((cfg.get("train", {}) or {}).get("eval_stride", 5))


def run_anomaly(cfg: dict, recs: dict[str, D.Recording], out_dir: Path, steps: int | None, log=_log) -> dict:
    mcfg = ModelConfig.load(cfg)
    tcfg = dict(cfg.get("train", {}) or {})
    W = mcfg.window
    tr = recs["train"]
    train_w = D.windows(tr, D.window_ends(tr, W), W)
    t0 = time.perf_counter()
    poses = None
    if "poses" in recs:  # library poses + the closed-loop training poses
        poses = np.concatenate([recs["poses"].x[0, :, :5], train_w[:, -1, :5]])
    model = train_anomaly(mcfg, tcfg, train_w, steps, log, poses)
    train_s = time.perf_counter() - t0
    path = out_dir / "anomaly" / "anomaly.pt"
    scripted = save_script(model, path)
    check = D.windows(recs["heldout"], D.window_ends(recs["heldout"], W, 97), W)
    diff = float(np.abs(scores(scripted, check) - scores(model, check)).max())
    metrics = {
        "model": repo_relative(path), "bytes": path.stat().st_size,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "config": dataclasses.asdict(mcfg),
        "train": {**tcfg, "steps": int(tcfg.get("steps", 4000) if steps is None else steps),
                                                     "windows": int(len(train_w)), "seconds": round(train_s, 1)},
        "rate_hz": float(D.DataConfig.load(cfg).rate_hz),
        "reference": {"window": float(model.win.ref), "pose": float(model.pose.ref)},
        "torchscript_max_abs_diff": diff,
        "eval": evaluate_anomaly(scripted, recs, W, eval_stride(cfg)),
    }
    atomic_write(out_dir / "anomaly" / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics


def run_intention(icfg_name: str, recs: dict[str, D.Recording], rate_hz: float, out_dir: Path, steps: int | None,
                  log=_log) -> dict:
    from atp_warp.control import intention as I

    icfg = I.IntentionConfig.load(icfg_name)
    tr, he = recs["train"], recs["heldout"]
    inp, tgt = I.dataset(tr.x, tr.valid, icfg.window, icfg.horizons, icfg.stride)
    t0 = time.perf_counter()
    net = I.fit(icfg, rate_hz, inp, tgt, steps, log)
    train_s = time.perf_counter() - t0
    path = out_dir / "intention" / "intention.pt"
    scripted = I.export(net, path)
    hin, htgt = I.dataset(he.x, he.valid, icfg.window, icfg.horizons, icfg.stride)
    pred = I.predict(scripted, hin)
    cv = net.constant_velocity(torch.from_numpy(hin)).numpy()
    learned, base = I.rmse(pred, htgt), I.rmse(cv, htgt)
    metrics = {
        "model": repo_relative(path), "bytes": path.stat().st_size,
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "config": dataclasses.asdict(icfg), "train_windows": int(len(inp)), "train_seconds": round(train_s, 1),
        "heldout_windows": int(len(hin)), "horizons_s": [h / rate_hz for h in icfg.horizons],
        "rmse_rad_J1_J4": {"learned": learned, "constant_velocity": base},
        "ratio_at_last_horizon": round(learned["last_horizon"] / base["last_horizon"], 4),
        "torchscript_max_abs_diff": float(np.abs(pred - I.predict(net, hin)).max()),
    }
    atomic_write(out_dir / "intention" / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m atp_warp.control.anomaly.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=None, help="output folder: OUT/anomaly/ and OUT/intention/ (assets to ship)")
    p.add_argument("--config", default="anomaly", help="anomaly config name under configs/ (default: anomaly)")
    p.add_argument("--intention-config", default="intention", help="intention config name (default: intention)")
    p.add_argument("--only", choices=("both", "anomaly", "intention"), default="both")
    p.add_argument("--steps", type=positive_int, default=None, help="anomaly training steps (default: config)")
    p.add_argument("--intention-steps", type=positive_int, default=None, help="intention training steps (default: config)")
    p.add_argument("--cache", default=None, help="folder keeping the simulated recordings between runs")
    p.add_argument("--evaluate", default=None, metavar="MODEL",
                   help="train nothing: score this anomaly model (TorchScript, e.g. assets/anomaly/anomaly.pt) on the "
                        "recordings of the current policy's loop; the metrics' eval JSON to stdout, no --out")
    return p


def main(argv: list[str] | None = None) -> int:
    torch.set_num_threads(1)
    try:
        args = build_parser().parse_args(argv)
        cfg = load_config(args.config)
        dcfg = D.DataConfig.load(cfg)
        import warp as wp

        wp.config.quiet = True
        if (args.out is None) == (args.evaluate is None):
            raise BadInput("give --out (train) or --evaluate MODEL (score it), one of the two")
        if args.evaluate is not None:
            if args.only != "both" or args.steps is not None or args.intention_steps is not None:
                raise BadInput("--evaluate trains nothing: drop --only, --steps and --intention-steps")
            model = load_script(args.evaluate)  # a missing file: BadInput
            try:
                W = int(model.window)
            except (RuntimeError, AttributeError) as e:
                raise BadInput(f"--evaluate {args.evaluate}: not an anomaly model ({type(e).__name__})") from None
            ev = evaluate_anomaly(model, build_recordings(dcfg, args.cache), W, eval_stride(cfg))
            print(json.dumps({"model": repo_relative(args.evaluate), "eval": ev}, indent=2))
            return 0
        out_dir = Path(args.out)
        report = {}
        if args.only in ("both", "anomaly"):
            recs = build_recordings(dcfg, args.cache)
            report["anomaly"] = run_anomaly(cfg, recs, out_dir, args.steps)
        if args.only in ("both", "intention"):
            # the intention predictor keeps the transparent-mode recordings (60 min of motion at 3 speeds; the
            # closed-loop data of the anomaly score are 8 min): its inputs, q_m and q̇_m, are the wearer's motion
            irecs = build_recordings(dataclasses.replace(dcfg, generator="transparent"), args.cache,
                                     names=("train", "heldout"))
            report["intention"] = run_intention(args.intention_config, irecs, dcfg.rate_hz, out_dir,
                                                args.intention_steps)
    except BadInput as e:
        print(str(e), file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
