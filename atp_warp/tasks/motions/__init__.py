"""Motion clips for the imitation MDP: the CONTRACTS §1 format, importers, the synthetic library, resolution.

    from atp_warp.tasks.motions import resolve_motions
    clips = resolve_motions("synthetic:train", fps=100)     # or a file, a folder, "synthetic/reach", …
    p_r, pdot_r = clips[0].reference()                       # [T, 15] each, through MyoArm's coupling G

Modules: :mod:`.clip` (Clip, load/save/validate, velocities, resampling), :mod:`.kinematics` (shoulder/elbow
decomposition), :mod:`.importers` (AMASS/SMPL, BVH, CSV), :mod:`.library` (synthetic clips, split),
:mod:`.resolve` (resolve_motions), :mod:`.cli` (``atp-motions`` / ``python -m atp_warp.tasks.motions``).
"""

from atp_warp.tasks.motions.clip import (Clip, derive_velocity, load_clip, reference_pose, resample, save_clip,
                                         validate)
from atp_warp.tasks.motions.importers import load_amass, load_bvh, load_csv, load_motion_file, save_csv
from atp_warp.tasks.motions.library import FAMILIES, clip_names, split_clips, split_names, synthetic
from atp_warp.tasks.motions.resolve import resolve_motions

__all__ = [
    "Clip", "derive_velocity", "load_clip", "reference_pose", "resample", "save_clip", "validate",
    "load_amass", "load_bvh", "load_csv", "load_motion_file", "save_csv",
    "FAMILIES", "clip_names", "split_clips", "split_names", "synthetic",
    "resolve_motions",
]
