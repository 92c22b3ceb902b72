"""Prebuild Warp's CUDA kernel cache for a GPU architecture on a machine without a GPU (NVRTC ahead of time).

A fresh GPU machine compiles every Warp module at its first launch (the device machines of issue 10: ~70 s for the
imitation env and training, ~200 s for the exo module before commit 99d37be). The compiled module is keyed by its
name and a hash of its code and options, and a module hash computed here for sm_90 is the one the GPU computes
(session 23: 43 of the 48 modules an H100 loaded for a training run, and the passivity controller, had the name
and hash of this script's output). Warp hashes the launch's block size into a module's variant, and on the CPU
every launch runs with block size 1, so the env run records the block size each launch asks for (the CUDA
one: mujoco-warp's tiled kernels ask for 32-128, a launch that names none gets 256) and this compiles those
variants (a module no launch of the run recorded: its default one). So this builds the cache here, in Warp's
own layout (``DIR/wp_<module>_<hash>/wp_<module>_<hash>.sm<arch>.cubin`` + ``.meta``), and the GPU machine copies
``DIR`` into its kernel cache folder (``bench/gpu_session.sh`` does when ``build/wcache`` was carried in; not under
``.devstage/``, which ``make-bundle.sh`` deletes).

Which modules: those the imitation env creates on a short CPU run (mujoco-warp's model-specific kernels exist only
once a model has been stepped; the run also resets every world), plus the exo stack's modules.

    python bench/warp_cache.py --out build/wcache              # sm_90 (H100 / H200), env + exo stack (~5 min)
    python bench/warp_cache.py --no-env --out DIR               # the exo stack only (bench/cuda_compile.py's list)
"""

from __future__ import annotations

import contextlib
import re
import shutil
import sys
import tempfile
from pathlib import Path

import warp as wp
from _common import emit
from cuda_compile import MODULES as EXO_STACK
from cuda_compile import check_arch, compile_module, load

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput


class _CudaDevice:  # what Warp's launch-size resolution reads of a device
    is_cpu = False


@contextlib.contextmanager
def cuda_block_dims():
    """Record, per Warp module, the block size each ``wp.launch`` / ``wp.launch_tiled`` inside the block would
    get on a CUDA device (on the CPU Warp runs them all with 1; Warp's own resolution gives a CUDA launch that
    names none, or one <= 0, its default of 256); yields the dict module name -> set of sizes."""
    from warp._src.context import _resolve_launch_block_dim

    seen: dict[str, set[int]] = {}
    launch, launch_tiled = wp.launch, wp.launch_tiled

    def arg(args, kwargs, name: str, index: int):
        return kwargs[name] if name in kwargs else args[index] if len(args) > index else None

    def note(args, kwargs, block_dim_index: int) -> None:
        bd = _resolve_launch_block_dim(_CudaDevice, arg(args, kwargs, "block_dim", block_dim_index))
        seen.setdefault(arg(args, kwargs, "kernel", 0).module.name, set()).add(int(bd))

    def launch_rec(*args, **kwargs):
        note(args, kwargs, 12)  # launch(kernel, dim, inputs, ..., max_blocks, block_dim): the 13th argument
        return launch(*args, **kwargs)

    def launch_tiled_rec(*args, **kwargs):
        note(args, kwargs, len(args))  # launch_tiled takes block_dim by keyword only
        return launch_tiled(*args, **kwargs)

    wp.launch, wp.launch_tiled = launch_rec, launch_tiled_rec
    try:
        yield seen
    finally:
        wp.launch, wp.launch_tiled = launch, launch_tiled


def create_env_kernels(steps: int = 3) -> None:
    """Step the imitation env (4 worlds, Warp's CPU device) with the shipped policy and reset every world, so
    mujoco-warp and the task create the kernels a GPU training run launches."""
    import torch

    from atp_warp.sim.backends import BackendConfig, BatchedBackend
    from atp_warp.tasks.imitation import ImitationTask, TaskConfig
    from atp_warp.tasks.motions import resolve_motions
    from atp_warp.tasks.policy_io import load_policy

    cfg = TaskConfig.from_yaml()
    be = BatchedBackend(BackendConfig(nworld=4, nsubsteps=cfg.nsubsteps, device="cpu"))
    task = ImitationTask(be, resolve_motions("synthetic:train"), cfg)
    policy = load_policy()
    with torch.inference_mode():
        obs = task.observations()
        for _ in range(steps):
            obs = task.step(policy(obs))[0]
        task.reset_worlds(torch.ones(4, dtype=torch.bool, device=be.torch_device))


def entry_name(cubin_name: str) -> str:
    """``<id>`` of ``<id>.sm<arch>[a|f].cubin``, ``<id>`` = wp_<module>_<hash>: Warp's cache folder and file stem
    (a module name may hold ".sm" itself: mujoco_warp._src.smooth)."""
    return re.sub(r"\.sm\d+[af]?\.cubin$", "", cubin_name)


def variants(m, recorded: set[int]) -> list[int]:
    """The block sizes to build for module ``m``: those its launches recorded, else its default. Not 1:
    mujoco-warp asks for 1 only on the CPU (its sparse-factor and elliptic-cone launches), which no GPU loads.
    Not the default beside recorded sizes, to keep the cache small enough to carry (the 5 tiled modules' default
    variants would add 6.8 MB to 11.9): a GPU loads it outside a launch only, where mujoco-warp asks
    ``wp.get_suggested_block_size`` (its collision and sparse-solver paths, which MyoArm-24's training does not take:
    all 48 modules of session 24's H100 log are built)."""
    return sorted(set(recorded) - {1}) or [m.options["block_dim"]]


def build(modules, arch: int, out: Path, block_dims: dict[str, set[int]] | None = None) -> list[dict]:
    """Compile each Warp module for sm_``arch`` (the block-size variants of :func:`variants`) and place its CUBIN
    and meta file in ``out`` in Warp's cache layout; one row per variant."""
    rows = []
    for m in modules:
        for bd in variants(m, (block_dims or {}).get(m.name, set())):
            with tempfile.TemporaryDirectory(prefix="atp_warp_cache_") as tmp:
                sec, (cubin,) = compile_module(m, arch, tmp, bd)  # <id>.sm<arch>[a|f].cubin
                stem = entry_name(cubin.name)
                dest = out / stem
                dest.mkdir(parents=True, exist_ok=True)
                for f in (cubin, cubin.with_name(stem + ".meta")):
                    shutil.copy2(f, dest / f.name)
                rows.append({"module": m.name, "block_dim": bd, "entry": stem,
                             "seconds": sec, "cubin_bytes": cubin.stat().st_size})
    return rows


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="cache folder to fill (Warp's layout; created)")
    ap.add_argument("--arch", type=int, default=90, help="CUDA architecture (90: H100 / H200)")
    ap.add_argument("--modules", nargs="+", default=list(EXO_STACK), help="Python modules holding Warp kernels "
                    "(default: the exo stack's)")
    ap.add_argument("--no-env", action="store_true", help="only --modules, not the imitation env's modules")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise BadInput(f"--out {out}: exists and is not an empty folder")
    named = [load(n) for n in args.modules]  # every name checked before Warp starts
    wp.config.log_level = wp.LOG_ERROR  # no banner (Warp still warns once on stderr that there is no driver)
    wp.init()
    from warp._src.context import user_modules

    check_arch(args.arch)
    modules = {m.__name__: wp.get_module(m.__name__) for m in named}
    block_dims: dict[str, set[int]] = {}
    if not args.no_env:
        with cuda_block_dims() as block_dims:
            create_env_kernels()
        for m in list(user_modules.values()):  # the modules the env run loaded on the CPU (Warp keys CPU
            if m.kernels and any(ctx is None for ctx, _ in m.execs):  # executables by context None)
                modules.setdefault(m.name, m)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = Path(tempfile.mkdtemp(prefix=out.name + ".", dir=out.parent))  # beside out: one rename at the end
    tmp_out.chmod(0o755)
    try:
        rows = build(list(modules.values()), args.arch, tmp_out, block_dims)
        if out.exists():
            out.rmdir()
        tmp_out.replace(out)  # the folder appears whole or not at all
    except BaseException:
        shutil.rmtree(tmp_out, ignore_errors=True)
        raise
    emit({"bench": "warp_cache", "arch": args.arch, "warp": wp.config.version, "out": str(out),
          "modules": rows, "cubin_bytes": sum(r["cubin_bytes"] for r in rows),
          "seconds": sum(r["seconds"] for r in rows)}, None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
