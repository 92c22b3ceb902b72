"""The training curve (the paper's ``fig:simu_train``) from one or more ``history.json`` files of ``train.py``.

    python -m atp_warp.tasks.training_plot RUN1/history.json RUN2/history.json --out curve.png [--csv curve.csv]

Histories of a run and its ``--resume`` continuations are concatenated in iteration order; wall time continues
across them. Plots the dataset RMSE per coordinate (Sh1, Sh2, Sh3, Elb, rad) and the mean reward against the
collected control steps, with the wall time on a second axis.
"""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import numpy as np

from atp_warp.cli import Parser, guarded, out_file
from atp_warp.config import BadInput, atomic_write
from atp_warp.sim import myoarm

SUSTAIN_ITERS = 20  # a crossing of the RMSE target counts once it holds this many iterations
RECORD_KEYS = ("iter", "wall_s", "steps_per_s", "collect_s", "learn_s", "rmse_rad", "rmse_mean_rad", "reward", "lr",
               "std")  # what rows() reads of each history record
CSV_FIELDS = ["iter", "samples", "wall_s", "Sh1", "Sh2", "Sh3", "Elb", "mean", "reward", "steps_per_s", "lr", "std"]


def load_histories(paths) -> list[dict]:
    """Concatenate the records of several histories by iteration (a later file wins a repeated iteration)."""
    by_iter: dict[int, dict] = {}
    wall0 = 0.0
    for p in paths:
        try:
            recs = json.loads(Path(p).read_text())
        except (OSError, ValueError) as e:
            raise BadInput(f"{p}: not a train.py history.json ({e})") from None
        if not isinstance(recs, list) or not recs or not all(isinstance(r, dict) and "iter" in r for r in recs):
            raise BadInput(f"{p}: not a train.py history.json (expected a list of per-iteration records)")
        missing = sorted({k for r in recs for k in RECORD_KEYS if k not in r})
        if missing:
            raise BadInput(f"{p}: history records lack {missing} (not a train.py history.json of this version)")
        for r in recs:
            by_iter[int(r["iter"])] = dict(r, wall_s=wall0 + float(r["wall_s"]))
        wall0 = max(r["wall_s"] for r in by_iter.values())
    return [by_iter[k] for k in sorted(by_iter)]


def rows(history: list[dict]) -> list[dict]:
    """One row per iteration with the cumulative control steps (steps_per_s × iteration time)."""
    out, samples = [], 0.0
    for r in history:
        samples += r["steps_per_s"] * (r["collect_s"] + r["learn_s"])  # = steps per env × envs
        out.append({"iter": r["iter"], "samples": samples, "wall_s": r["wall_s"],
                    **dict(zip(myoarm.PAPER_LABELS, r["rmse_rad"])), "mean": r["rmse_mean_rad"],
                    "reward": r["reward"], "steps_per_s": r["steps_per_s"], "lr": r["lr"], "std": r["std"]})
    return out


def first_sustained(table: list[dict], target: float = 0.1, sustain: int = SUSTAIN_ITERS) -> dict | None:
    """The first row from which the mean RMSE stays ≤ ``target`` for ``sustain`` rows (None if none does).

    A single row does not count: the first iteration after a ``--resume`` starts every episode afresh on the
    reference, so its short episodes score far below the run's level (session 13's "first at iteration 1 294" and
    session 19's "1 044" were such rows, docs/design.md).
    """
    for i, r in enumerate(table):
        window = table[i:i + sustain]
        if len(window) == sustain and all(q["mean"] <= target for q in window):
            return r
    return None


def plot(table: list[dict], title: str = "") -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["samples"] / 1e6 for r in table]
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for lab in myoarm.PAPER_LABELS:
        ax.plot(x, [r[lab] for r in table], lw=1, label=lab)
    ax.plot(x, [r["mean"] for r in table], "k", lw=2, label="mean")
    ax.axhline(0.1, color="gray", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_ylabel("dataset RMSE [rad]")
    ax.legend(ncol=5, fontsize=8)
    ax.set_title(title or "MyoArm-24 imitation training")
    wall_min = np.array([r["wall_s"] / 60 for r in table])
    xs = np.asarray(x)
    top = ax.secondary_xaxis("top", functions=(lambda s: np.interp(s, xs, wall_min), lambda m: np.interp(m, wall_min, xs)))
    top.set_xlabel("wall time [min]")
    axr.plot(x, [r["reward"] for r in table], "C3", lw=1)
    axr.set_ylabel("mean reward per step")
    axr.set_xlabel("control steps [M]")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def to_csv(table: list[dict]) -> str:
    lines = [",".join(CSV_FIELDS)]
    lines += [",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in CSV_FIELDS) for r in table]
    return "\n".join(lines) + "\n"


@guarded
def main(argv=None) -> int:
    ap = Parser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("history", nargs="+", help="history.json files of train.py (a run and its resumes)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--csv", default=None, help="also write the per-iteration table as CSV")
    ap.add_argument("--title", default="")
    a = ap.parse_args(argv)
    out_file(a.out, "--out", suffix=".png")
    out_file(a.csv, "--csv", suffix=".csv")
    table = rows(load_histories(a.history))
    if len(table) < 2 or not table[-1]["samples"] > table[0]["samples"]:  # NaN steps/s included
        raise BadInput(f"{len(table)} iteration(s) and no control steps counted between the first and the last: "
                       "a training curve needs two iterations apart")
    atomic_write(a.out, plot(table, a.title))
    if a.csv:
        atomic_write(a.csv, to_csv(table))
    first = first_sustained(table)
    print(f"{len(table)} iterations, {table[-1]['samples'] / 1e6:.1f} M control steps, "
          f"{table[-1]['wall_s'] / 60:.1f} min; last mean RMSE {table[-1]['mean']:.3f} rad; "
          + (f"≤ 0.1 rad from iteration {first['iter']} ({first['wall_s']:.0f} s) for {SUSTAIN_ITERS} iterations"
             if first else f"never ≤ 0.1 rad for {SUSTAIN_ITERS} iterations"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
