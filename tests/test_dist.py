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


def test_sweep_shards_merge_to_the_single_run(tmp_path):
    """Two shards of a small sweep, merged, give the rows of the unsharded run (issue 11.2)."""
    import csv

    from atp_warp.sweep.cli import main

    cfg = "configs/sweeps/paper_tanks.yaml"
    common = ["--config", cfg, "--limit", "6", "--seconds", "0.05", "--device", "cpu", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    for k in range(2):
        assert main([*common, "--out", str(tmp_path / "two"), "--shard", f"{k}/2"]) == 0
    assert main(["--merge", str(tmp_path / "two")]) == 0
    read = lambda p: list(csv.reader(open(p)))  # noqa: E731
    one, two = read(tmp_path / "one" / "results.csv"), read(tmp_path / "two" / "results.csv")
    assert len(one) > 2
    assert one == two  # each world is independent of its batch: the merged shards equal the one-batch run
    import json

    s = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert s["shards"] == 2 and s["pairs"] == len(one) - 1 and s["complete"]
    assert main(["--merge", str(tmp_path / "one")]) == 2  # no shards there: bad input
