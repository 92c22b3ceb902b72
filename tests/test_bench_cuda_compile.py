"""bench/cuda_compile.py: a module's CUDA compile (NVRTC, no GPU) is timed into a fresh folder and reported;
a module that does not import is one error line, exit 2, before anything compiles or is written."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import cuda_compile  # noqa: E402


def test_times_a_small_module_and_refuses_a_missing_one(tmp_path, capsys):
    out = tmp_path / "cc.json"
    # backends_warp: a few small kernels (0.8 s on an H100 host), compiled from an empty folder every time
    assert cuda_compile.main(["--modules", "atp_warp.sim.backends_warp", "--arch", "90", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["arch"] == 90 and [r["module"] for r in d["modules"]] == ["atp_warp.sim.backends_warp"]
    assert d["modules"][0]["seconds"] > 0.0 and d["modules"][0]["cubin_bytes"] > 1000  # a CUBIN was written
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    assert cuda_compile.main(["--modules", "atp_warp.sim.backends_warp", "no_such_module", "--out", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --modules: cannot import no_such_module: No module named 'no_such_module'"]
    assert not bad.exists()
    assert cuda_compile.main(["--arch", "7"]) == 2
