"""A sweep split over the GPUs of one host (issue 11.2): each process runs a contiguous shard of the planned
pairs into ``OUT/shard-K-of-W/``; ``merge`` joins the shards into ``OUT/results.csv`` and ``OUT/summary.json``
(CONTRACTS §3, rows by pair id).

    torchrun --nproc_per_node 4 sweep.py --config C --out OUT     # rank K runs shard K of 4 on cuda:K
    python sweep.py --merge OUT
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

from atp_warp.config import BadInput, atomic_write
from atp_warp.dist import shard

_SHARD = re.compile(r"^shard-(\d+)-of-(\d+)$")


def parse_shard(text: str) -> tuple[int, int]:
    """``K/W`` → (K, W) with 0 ≤ K < W."""
    m = re.fullmatch(r"(\d+)/(\d+)", text or "")
    if not m or not 0 <= int(m[1]) < int(m[2]):
        raise BadInput(f"--shard {text!r}: expected K/W with 0 <= K < W")
    return int(m[1]), int(m[2])


def shard_dir(out: Path, k: int, w: int) -> Path:
    return out / f"shard-{k}-of-{w}"


def take_shard(pairs: list, k: int, w: int) -> list:
    """The pairs of shard k of w (contiguous in plan order; pair ids are kept)."""
    return [pairs[i] for i in shard(len(pairs), k, w)]


def merge(out: Path) -> dict:
    """Join ``OUT/shard-*-of-W`` into ``OUT/results.csv`` + ``OUT/summary.json``; BadInput if shards are missing."""
    out = Path(out)
    found = {}
    for d in sorted(out.glob("shard-*-of-*")):
        m = _SHARD.match(d.name)
        if m and (d / "results.csv").is_file() and (d / "summary.json").is_file():
            found.setdefault(int(m[2]), {})[int(m[1])] = d
    if len(found) != 1:
        raise BadInput(f"{out}: expected the shards of one split (shard-K-of-W folders), found {sorted(found) or 'none'}")
    (w, dirs), = found.items()
    missing = sorted(set(range(w)) - set(dirs))
    if missing:
        raise BadInput(f"{out}: shards {missing} of {w} are missing")
    header, rows, sums = None, [], [json.loads((dirs[k] / "summary.json").read_text()) for k in range(w)]
    for k in range(w):
        with open(dirs[k] / "results.csv", newline="") as f:
            r = list(csv.reader(f))
        if header is None:
            header = r[0]
        elif r[0] != header:
            raise BadInput(f"{dirs[k]}: results.csv columns differ from shard 0")
        rows += r[1:]
    rows.sort(key=lambda row: int(row[0]))
    lines = [",".join(header)] + [",".join(r) for r in rows]
    atomic_write(out / "results.csv", "\n".join(lines) + "\n")
    s0 = sums[0]
    sim_wall = max(s.get("sim_wall_s", 0.0) for s in sums)
    steps = sum(s.get("pair_steps", 0) for s in sums)
    summary = {**{k: v for k, v in s0.items() if k not in ("device", "device_name", "plots", "rrd")},
               "pairs": sum(s["pairs"] for s in sums), "passive_pairs": sum(s["passive_pairs"] for s in sums),
               "nan_pairs": sum(s["nan_pairs"] for s in sums),
               "flagged_pairs": sum(s.get("flagged_pairs", 0) for s in sums), "wall_s": max(s["wall_s"] for s in sums),
               "sim_wall_s": sim_wall, "pair_steps": steps, "pair_steps_per_s": steps / max(sim_wall, 1e-9),
               "complete": all(s.get("complete", False) for s in sums), "shards": w,
               "device": [s.get("device") for s in sums], "device_name": [s.get("device_name") for s in sums]}
    atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
