"""bench/cuda_compile.py: a module's CUDA compile (NVRTC, no GPU) is timed into a fresh folder and reported;
a module that does not import or holds no kernel, and an architecture NVRTC lacks, are one error line and exit 2,
with nothing written."""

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
    for argv, line in ((["--modules", "json"], "error: --modules: json defines no Warp kernel"),
                       (["--arch", "60"], "error: --arch 60: this Warp's NVRTC compiles for ")):
        assert cuda_compile.main(argv + ["--out", str(bad)]) == 2
        err = [e for e in capsys.readouterr().err.splitlines() if "CUDA warning" not in e]  # Warp's, no driver
        assert len(err) == 1 and err[0].startswith(line)
        assert not bad.exists()
