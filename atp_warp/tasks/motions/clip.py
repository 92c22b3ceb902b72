"""Motion clips: the CONTRACTS §1 ``.npz`` format, validation, velocities, resampling and p_r expansion.

A clip is a uniformly sampled trajectory of MyoArm's four independent coordinates q_h (``INDEPENDENT`` order) in
radians. File keys: ``fps`` (scalar ≥ 10), ``joint_names`` (exactly the 4 names, in order), ``qpos`` [T, 4]
(T ≥ 2), optional ``source`` (string) and ``qvel`` [T, 4] (rad/s). Every rejection is a :class:`BadInput` with
one line that names the file and, for bad values, the first bad frame.

Velocities, when a file has none (:func:`derive_velocity`): Savitzky–Golay differentiation, a cubic fitted by
least squares over a 0.1 s window (odd, ≥ 5 samples) around each sample and differentiated analytically; exact
for cubics, and for human motion (≲ 10 Hz) it is close to the true derivative while suppressing sample noise.
Clips shorter than the window use a shorter odd window; below 5 samples, second-order finite differences.

Resampling (:func:`resample`): shape-preserving piecewise-cubic Hermite interpolation (PCHIP) of qpos and of
qvel; PCHIP never overshoots the samples, so a resampled clip stays inside the joint ranges. No anti-alias
filter is applied when downsampling (human motion is slow compared with any control rate ≥ 10 Hz).
"""

from __future__ import annotations

import dataclasses
import io
import os
import zipfile
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.signal import savgol_filter

from atp_warp.config import BadInput, atomic_write
from atp_warp.sim.myoarm import INDEPENDENT, expand_pose, info

MIN_FPS = 10.0
SG_WINDOW_S = 0.1
SG_POLYORDER = 3
RANGE_TOL = 1e-9  # rad of slack on the range check (floating-point round trips)
CLIP_HINT = "clip it to the range first (atp-motions convert --clip-to-range, or clip_to_range=True)"


def derive_velocity(qpos: np.ndarray, fps: float, window_s: float = SG_WINDOW_S) -> np.ndarray:
    """Smoothed time derivative [T, n] of qpos [T, n] sampled at fps (Savitzky–Golay, see module doc)."""
    qpos = np.asarray(qpos, float)
    T = len(qpos)
    win = int(round(window_s * fps)) | 1
    win = max(win, SG_POLYORDER + 2)
    if win > T:
        win = T if T % 2 else T - 1
    if win < SG_POLYORDER + 2:
        return np.gradient(qpos, 1.0 / fps, axis=0, edge_order=2 if T >= 3 else 1)
    return savgol_filter(qpos, win, SG_POLYORDER, deriv=1, delta=1.0 / fps, axis=0, mode="interp")


@dataclasses.dataclass(eq=False)  # arrays inside: compare clips field by field
class Clip:
    """One motion: q_h [T, 4] (rad) and q̇_h [T, 4] (rad/s) sampled at ``fps``, in ``INDEPENDENT`` order.

    qvel=None derives velocities from qpos (:func:`derive_velocity`). ``name`` is a stable identifier (file stem or
    library name), ``source`` where the clip came from (path, importer, generator and seed).
    """

    fps: float
    qpos: np.ndarray
    qvel: np.ndarray | None = None
    source: str = ""
    name: str = ""

    def __post_init__(self) -> None:
        self.fps = float(self.fps)
        self.qpos = np.asarray(self.qpos, dtype=float)
        if self.qvel is None and self.qpos.ndim == 2 and len(self.qpos) >= 2:
            self.qvel = derive_velocity(self.qpos, self.fps)
        elif self.qvel is not None:
            self.qvel = np.asarray(self.qvel, dtype=float)

    @property
    def num_frames(self) -> int:
        return len(self.qpos)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame, (T − 1) / fps."""
        return (len(self.qpos) - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.qpos)) / self.fps

    def resample(self, fps: float) -> Clip:
        return resample(self, fps)

    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        return reference_pose(self)

    def save(self, path: str | os.PathLike) -> None:
        save_clip(self, path)


def _first_bad_frame(mask: np.ndarray) -> tuple[int, int]:
    """(frame, joint) of the first True in a [T, 4] mask."""
    frame = int(np.argmax(mask.any(axis=1)))
    return frame, int(np.argmax(mask[frame]))


def _check_joint_names(where: str, names) -> None:
    names = [str(n) for n in np.atleast_1d(names)]
    unknown = [n for n in names if n not in INDEPENDENT]
    if unknown:
        raise BadInput(f"{where}: unknown joint name {unknown[0]!r} in joint_names (expected exactly "
                       f"{', '.join(INDEPENDENT)})")
    if tuple(names) != INDEPENDENT:
        raise BadInput(f"{where}: joint_names {names} are missing or misordered (expected exactly "
                       f"{', '.join(INDEPENDENT)}, in this order)")


def _check_finite(where: str, key: str, x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        f, j = _first_bad_frame(bad)
        raise BadInput(f"{where}: frame {f}: {key}[{INDEPENDENT[j]}] is {x[f, j]} (NaN/Inf not allowed)")


def check_arrays(where: str, fps, qpos, qvel=None, joint_names=INDEPENDENT, clip_to_range: bool = False
                 ) -> tuple[float, np.ndarray, np.ndarray | None]:
    """Validate clip arrays against CONTRACTS §1; returns (fps, qpos, qvel) as float arrays.

    where: the file (or clip) name the error line starts with. clip_to_range: clip angles outside
    ``info().range_h`` into it (and zero qvel on the clipped samples) instead of rejecting.
    """
    _check_joint_names(where, joint_names)
    fps_arr = np.asarray(fps)
    if fps_arr.size != 1 or not np.issubdtype(fps_arr.dtype, np.number):
        raise BadInput(f"{where}: fps must be a number, got {fps_arr.tolist()!r}")
    fps = float(fps_arr.reshape(()))
    if not np.isfinite(fps) or fps < MIN_FPS:
        raise BadInput(f"{where}: fps = {fps:g} is below the minimum {MIN_FPS:g}")
    qpos = np.asarray(qpos)
    if not np.issubdtype(qpos.dtype, np.number):
        raise BadInput(f"{where}: qpos must be numeric, got dtype {qpos.dtype}")
    qpos = qpos.astype(float)
    if qpos.ndim != 2 or qpos.shape[1] != 4:
        raise BadInput(f"{where}: qpos has shape {list(qpos.shape)}, expected [T, 4]")
    if len(qpos) < 2:
        raise BadInput(f"{where}: qpos has T = {len(qpos)} frame(s), need T >= 2")
    _check_finite(where, "qpos", qpos)
    if qvel is not None:
        qvel = np.asarray(qvel)
        if not np.issubdtype(qvel.dtype, np.number) or qvel.shape != qpos.shape:
            raise BadInput(f"{where}: qvel has shape {list(qvel.shape)}, expected {list(qpos.shape)} like qpos")
        qvel = qvel.astype(float)
        _check_finite(where, "qvel", qvel)
    lo, hi = info().range_h[:, 0], info().range_h[:, 1]
    out = (qpos < lo - RANGE_TOL) | (qpos > hi + RANGE_TOL)
    if out.any():
        if not clip_to_range:
            f, j = _first_bad_frame(out)
            raise BadInput(f"{where}: frame {f}: {INDEPENDENT[j]} = {qpos[f, j]:.4f} rad is outside the MyoArm "
                           f"range [{lo[j]:.4f}, {hi[j]:.4f}] ({CLIP_HINT})")
        qpos = np.clip(qpos, lo, hi)
        if qvel is not None:
            qvel = np.where(out, 0.0, qvel)
    return fps, qpos, qvel


def validate(clip: Clip, clip_to_range: bool = False, where: str | None = None) -> Clip:
    """A checked copy of an in-memory clip (errors name ``where``, default the clip's name or source)."""
    where = where or clip.name or clip.source or "clip"
    fps, qpos, qvel = check_arrays(where, clip.fps, clip.qpos, clip.qvel, INDEPENDENT, clip_to_range)
    return Clip(fps, qpos, qvel, clip.source, clip.name)


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise BadInput(f"{path}: motion file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise BadInput(f"{path}: not a readable .npz file ({str(e).splitlines()[0] if str(e) else type(e).__name__})"
                       ) from None


def clip_from_arrays(path: Path, data: dict[str, np.ndarray], clip_to_range: bool = False) -> Clip:
    """Clip from the arrays of a CONTRACTS §1 file (already read); errors name ``path``."""
    missing = [k for k in ("fps", "joint_names", "qpos") if k not in data]
    if missing:
        raise BadInput(f"{path}: missing key {missing[0]!r} (a motion clip needs fps, joint_names, qpos)")
    fps, qpos, qvel = check_arrays(str(path), data["fps"], data["qpos"], data.get("qvel"),
                                   data["joint_names"], clip_to_range)
    source = str(data["source"]) if "source" in data else str(path)
    return Clip(fps, qpos, qvel, source=source, name=path.stem)


def load_clip(path: str | os.PathLike, clip_to_range: bool = False) -> Clip:
    """Load and validate a CONTRACTS §1 ``.npz`` clip (name = file stem)."""
    p = Path(path)
    return clip_from_arrays(p, _read_npz(p), clip_to_range)


def save_clip(clip: Clip, path: str | os.PathLike) -> None:
    """Write a clip as CONTRACTS §1 ``.npz`` (float64, with qvel and source) atomically; validates first."""
    p = Path(path)
    checked = validate(clip, where=str(p))
    buf = io.BytesIO()
    np.savez_compressed(buf, fps=np.float64(checked.fps), joint_names=np.array(INDEPENDENT),
                        qpos=checked.qpos, qvel=checked.qvel, source=np.array(checked.source))
    atomic_write(p, buf.getvalue())


def resample(clip: Clip, fps: float) -> Clip:
    """The clip at another rate over the same time span: frames k / fps, k = 0 … ⌊duration · fps⌋ (PCHIP)."""
    fps = float(fps)
    if not np.isfinite(fps) or fps < MIN_FPS:
        raise BadInput(f"resample: fps = {fps:g} is below the minimum {MIN_FPS:g}")
    if fps == clip.fps:
        return Clip(fps, clip.qpos.copy(), clip.qvel.copy(), clip.source, clip.name)
    n = int(np.floor(clip.duration * fps + 1e-9)) + 1
    if n < 2:
        raise BadInput(f"{clip.name or 'clip'}: {clip.duration:.3f} s is too short to resample at {fps:g} fps")
    t_old, t_new = clip.times, np.arange(n) / fps
    qpos = PchipInterpolator(t_old, clip.qpos, axis=0)(t_new)
    qvel = PchipInterpolator(t_old, clip.qvel, axis=0)(t_new)
    return Clip(fps, qpos, qvel, clip.source, clip.name)


def reference_pose(clip: Clip) -> tuple[np.ndarray, np.ndarray]:
    """(p_r, ṗ_r), each [T, 15]: the 15-joint reference pose and velocity of the imitation MDP, p = G q_h."""
    return expand_pose(clip.qpos), expand_pose(clip.qvel)
