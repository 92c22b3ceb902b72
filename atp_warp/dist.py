"""Multi-process (one process per GPU, torchrun) helpers: rank facts from the environment, rank-dependent seeds,
and contiguous sharding of N items (sweep pairs) over the ranks. Pure functions, tested on the CPU."""

from __future__ import annotations

import dataclasses
import os


@dataclasses.dataclass(frozen=True)
class RankInfo:
    rank: int  # global rank (RANK)
    local_rank: int  # GPU index on this host (LOCAL_RANK)
    world_size: int  # number of processes (WORLD_SIZE)

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def device(self) -> str:
        return f"cuda:{self.local_rank}"


def rank_info(env: dict | None = None) -> RankInfo:
    """Rank, local rank and world size as torchrun sets them (1 process when unset)."""
    e = os.environ if env is None else env
    world = int(e.get("WORLD_SIZE", "1"))
    rank, local = int(e.get("RANK", "0")), int(e.get("LOCAL_RANK", "0"))
    if world < 1 or not 0 <= rank < world or not 0 <= local < world:
        raise ValueError(f"bad torchrun environment: RANK={rank} LOCAL_RANK={local} WORLD_SIZE={world}")
    return RankInfo(rank, local, world)


def rank_seed(seed: int, rank: int) -> int:
    """Seed of one rank: distinct per rank, equal to ``seed`` on rank 0 (single-process runs are unchanged)."""
    return seed + 1_000_003 * rank


def shard(n: int, rank: int, world_size: int) -> range:
    """Contiguous slice of ``range(n)`` owned by ``rank``; sizes differ by at most one, the union is range(n)."""
    base, extra = divmod(n, world_size)
    start = rank * base + min(rank, extra)
    return range(start, start + base + (1 if rank < extra else 0))
