"""Rank facts, rank-dependent seeds and sharding for multi-GPU training and sweeps (issue 11, CPU part)."""

import pytest

from atp_warp.dist import rank_info, rank_seed, shard


def test_rank_info_from_torchrun_environment():
    r = rank_info({"WORLD_SIZE": "4", "RANK": "2", "LOCAL_RANK": "2"})
    assert (r.rank, r.world_size, r.distributed, r.device) == (2, 4, True, "cuda:2")
    assert not rank_info({}).distributed
    with pytest.raises(ValueError):
        rank_info({"WORLD_SIZE": "2", "RANK": "2"})


def test_rank_seeds_distinct_and_rank0_unchanged():
    seeds = [rank_seed(7, r) for r in range(8)]
    assert seeds[0] == 7 and len(set(seeds)) == 8
    # no collision between neighbouring base seeds on different ranks for realistic seed ranges
    assert not set(rank_seed(s, 1) for s in range(1000)) & set(rank_seed(s, 0) for s in range(1000))


@pytest.mark.parametrize("n,world", [(10, 3), (3, 4), (0, 2), (10_000, 8), (7, 1)])
def test_shards_partition_the_items(n, world):
    parts = [shard(n, r, world) for r in range(world)]
    flat = [i for p in parts for i in p]
    assert flat == list(range(n))  # contiguous, ordered, complete, no overlap
    assert max(map(len, parts)) - min(map(len, parts)) <= 1
