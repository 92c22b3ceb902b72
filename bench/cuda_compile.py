"""Cold CUDA compile time of atp-warp's Warp modules, measured without a GPU (NVRTC ahead of time).

A fresh GPU machine compiles every Warp module on its first launch; on the device machines that is the first
minutes of a call (the exo module took 198-201 s on an H100 host in sessions 22 and 23). Warp compiles CUDA code
ahead of time with no driver (``wp.compile_aot_module``), so this bench times each module's compile for one
architecture into an empty cache folder, on any machine. Prints one JSON object (and writes it with --out).

    python bench/cuda_compile.py                                    # the exo-stack modules for sm_90 (H100/H200)
    python bench/cuda_compile.py --modules atp_warp.sweep.pairs_warp --arch 90 --out bench/results/cuda_compile.json
"""

from __future__ import annotations

import importlib
import sys
import tempfile
import time
from pathlib import Path

import warp as wp
from _common import cpu_name, emit
from warp._src.context import Module

from atp_warp.cli import Parser, guarded
from atp_warp.config import BadInput

MODULES = ("atp_warp.sim.exo.dynamics_warp", "atp_warp.control.passivity.controller_warp",
           "atp_warp.control.anomaly.sim", "atp_warp.sweep.pairs_warp")


def load(name: str):
    """The Python module ``name`` (bad input if it does not import or defines no Warp kernel)."""
    try:
        module = importlib.import_module(name)
    except ImportError as e:
        raise BadInput(f"--modules: cannot import {name}: {e}") from None
    if not wp.get_module(name).kernels:
        raise BadInput(f"--modules: {name} defines no Warp kernel")
    return module


def check_arch(arch: int) -> None:
    """Bad input unless this Warp's NVRTC compiles for sm_``arch`` (after ``wp.init()``)."""
    from warp._src.context import runtime

    archs = sorted(runtime.nvrtc_supported_archs)
    if arch not in archs:
        raise BadInput(f"--arch {arch}: this Warp's NVRTC compiles for {', '.join(map(str, archs))}")


@wp.kernel(module="unique", enable_backward=False)
def _warmup_kernel(x: wp.array(dtype=float)):
    x[wp.tid()] = 1.0


def warmup(arch: int) -> None:
    """Compile one trivial kernel first, so NVRTC's one-off start (~0.4 s) is not charged to the first module."""
    with tempfile.TemporaryDirectory(prefix="atp_cuda_compile_") as cache:
        compile_module(_warmup_kernel.module, arch, cache)


def compile_module(module, arch: int, cache: str, block_dim: int | None = None) -> tuple[float, list[Path]]:
    """Seconds to compile ``module``'s Warp kernels for sm_``arch`` into the empty folder ``cache``, and the
    CUBIN files it wrote there (``<id>.sm<arch>.cubin``, its ``<id>.meta`` beside it): what ``Module.load`` on a
    CUDA device compiles, as ``wp.compile_aot_module`` does, for the variant of a launch with ``block_dim``
    (Warp hashes it into ``<id>``; default the module's own, compile_aot_module's only one)."""
    m = module if isinstance(module, Module) else wp.get_module(module.__name__)
    t0 = time.perf_counter()
    m._compile(None, cache, output_arch=arch, use_ptx=False, options=m.resolve_options(wp.config, block_dim))
    return time.perf_counter() - t0, sorted(Path(cache).glob("*.cubin"))


@guarded
def main(argv: list[str] | None = None) -> int:
    ap = Parser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modules", nargs="+", default=list(MODULES), help="Python modules holding Warp kernels")
    ap.add_argument("--arch", type=int, default=90, help="CUDA architecture (90: H100 / H200)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    modules = [load(name) for name in args.modules]  # every name checked before Warp starts
    wp.config.log_level = wp.LOG_ERROR  # no banner (Warp still warns once on stderr that there is no driver)
    wp.init()
    check_arch(args.arch)
    warmup(args.arch)
    rows = []
    for name, module in zip(args.modules, modules):
        with tempfile.TemporaryDirectory(prefix="atp_cuda_compile_") as cache:
            sec, cubins = compile_module(module, args.arch, cache)
            rows.append({"module": name, "seconds": sec, "cubin_bytes": sum(f.stat().st_size for f in cubins)})
    emit({"bench": "cuda_compile", "arch": args.arch, "warp": wp.config.version, "host": cpu_name(),
          "method": "Module._compile for the arch into an empty folder, as wp.compile_aot_module (NVRTC, no GPU "
                    "needed)", "modules": rows}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
