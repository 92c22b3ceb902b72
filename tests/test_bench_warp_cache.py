"""bench/warp_cache.py: a module compiled for sm_90 lands in Warp's cache layout under its own hash (the name and
hash a GPU looks up: session 23 matched them against an H100's load log, bench/warp_cache.py's docstring); a
non-empty --out, a missing module and an architecture NVRTC lacks are one error line, exit 2, nothing written."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import warp_cache  # noqa: E402


def test_layout_and_bad_input(tmp_path, capsys):
    out = tmp_path / "sub" / "wcache"
    assert warp_cache.main(["--no-env", "--modules", "atp_warp.sim.backends_warp", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    (row,) = d["modules"]
    assert row["module"] == "atp_warp.sim.backends_warp" and row["entry"].startswith("wp_atp_warp.sim.backends_warp_")
    entries = sorted(p.name for p in out.iterdir())
    assert entries == [row["entry"]]
    files = sorted(p.name for p in (out / row["entry"]).iterdir())
    assert files == [row["entry"] + ".meta", row["entry"] + ".sm90.cubin"]
    assert (out / row["entry"] / files[1]).stat().st_size == row["cubin_bytes"] > 1000
    assert sorted(p.name for p in out.parent.iterdir()) == ["wcache"]  # no temporary folder left beside it
    # the folder is the one Warp looks up: with it as the kernel cache, an sm_90 CUBIN build finds the files
    # and compiles nothing (Module._compile returns False for a cache hit)
    import warp as wp

    m = wp.get_module("atp_warp.sim.backends_warp")
    assert row["entry"] == m.get_module_identifier()
    saved = wp.config.kernel_cache_dir
    try:
        wp.config.kernel_cache_dir = str(out)
        assert m._compile(None, output_arch=90, use_ptx=False) is False
    finally:
        wp.config.kernel_cache_dir = saved
    for argv, line in ((["--out", str(out)], f"error: --out {out}: exists and is not an empty folder"),
                       (["--modules", "no_such_module", "--out", str(tmp_path / "a")],
                        "error: --modules: cannot import no_such_module"),
                       (["--arch", "61", "--no-env", "--out", str(tmp_path / "b")], "error: --arch 61: ")):
        assert warp_cache.main(argv) == 2
        err = [e for e in capsys.readouterr().err.splitlines() if "CUDA warning" not in e]  # Warp's, no driver
        assert len(err) == 1 and err[0].startswith(line), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


def test_entry_name_strips_only_the_architecture_suffix():
    assert warp_cache.entry_name("wp_mujoco_warp._src.smooth_6847a03.sm90.cubin") == "wp_mujoco_warp._src.smooth_6847a03"
    assert warp_cache.entry_name("wp_x_1a2b3c4.sm90a.cubin") == "wp_x_1a2b3c4"


def test_a_launch_block_size_is_compiled_as_the_variant_a_gpu_loads(tmp_path):
    """On the CPU every launch runs with block size 1; cuda_block_dims records the CUDA one (a launch_tiled's
    block_dim, 256 for a launch that names none), and build compiles that variant: the entry is the name and hash
    Warp looks up for it (session 24: with this, all 48 modules an H100 loaded for training matched by hash)."""
    import warp as wp

    @wp.kernel(module="unique", enable_backward=False)
    def lanes(x: wp.array(dtype=float)):
        i, lane = wp.tid()
        if lane == 0:
            x[i] = 1.0

    import numpy as np
    from warp._src.context import _resolve_launch_block_dim

    class Gpu:  # what Warp resolves a CUDA launch's block size with
        is_cpu = False

    assert _resolve_launch_block_dim(Gpu(), None) == 256  # the size the recorded sets below expect
    launch, launch_tiled = wp.launch, wp.launch_tiled
    x = wp.zeros(4, dtype=float, device="cpu")
    with warp_cache.cuda_block_dims() as seen:
        wp.launch_tiled(lanes, dim=[4], inputs=[x], block_dim=64, device="cpu")
        wp.launch(lanes, dim=[4, 1], inputs=[x], device="cpu")
    assert (wp.launch, wp.launch_tiled) == (launch, launch_tiled)  # restored
    m = lanes.module
    assert seen == {m.name: {64, 256}}
    assert x.numpy().tolist() == [1.0] * 4
    # a positional block size (launch's 13th argument), a numpy integer, 0 and below (CUDA: the default)
    with warp_cache.cuda_block_dims() as other:
        wp.launch(lanes, [4, 1], [x], [], [], [], "cpu", None, False, True, False, 0, 32)
        wp.launch_tiled(lanes, dim=[4], inputs=[x], block_dim=np.int64(128), device="cpu")
        wp.launch_tiled(lanes, dim=[4], inputs=[x], block_dim=0, device="cpu")
        wp.launch(lanes, dim=[4, 1], inputs=[x], device="cpu", block_dim=-3)
        wp.launch(kernel=lanes, dim=[4, 1], inputs=[x], device="cpu", block_dim=96)  # the kernel by keyword
    assert other == {m.name: {32, 96, 128, 256}}
    try:  # the patch is undone when the block raises
        with warp_cache.cuda_block_dims():
            raise KeyError("x")
    except KeyError:
        pass
    assert (wp.launch, wp.launch_tiled) == (launch, launch_tiled)
    # a size of 1 is mujoco-warp's CPU-only choice (no GPU loads it); the default where nothing else is left
    assert warp_cache.variants(m, {1, 64}) == [64]
    assert warp_cache.variants(m, {1}) == warp_cache.variants(m, set()) == [256]
    rows = warp_cache.build([m], 90, tmp_path, seen)
    assert [r["block_dim"] for r in rows] == [64, 256]
    assert [r["entry"] for r in rows] == [m.get_module_identifier(block_dim=b) for b in (64, 256)]
    assert rows[0]["entry"] != rows[1]["entry"]
    saved = wp.config.kernel_cache_dir
    try:
        wp.config.kernel_cache_dir = str(tmp_path)
        for b in (64, 256):  # what Module.load(cuda device, b) would look up: found, nothing compiled
            assert m._compile(None, output_arch=90, use_ptx=False, options=m.resolve_options(wp.config, b)) is False
    finally:
        wp.config.kernel_cache_dir = saved
