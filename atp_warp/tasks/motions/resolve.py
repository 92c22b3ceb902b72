"""``resolve_motions``: what train / play / sweep accept as a motion (CONTRACTS §1, last line).

A spec is one of
  * a motion file: a clip ``.npz`` (CONTRACTS §1), an AMASS / SMPL ``.npz``, a ``.bvh`` or a ``.csv``;
  * a folder: every such file directly in it, in sorted name order (AMASS ``shape.npz`` files are skipped);
  * a library name: ``synthetic``, ``synthetic/<family>`` or ``synthetic/<clip>``;
  * extra clips of a library family, outside the library: ``extra/<family>/<n>`` (:func:`library.extra_clips`);
optionally followed by ``:train`` or ``:heldout`` to keep one side of :func:`library.split_clips`, or a list of
specs (concatenated), as a Python list or one string joined by ``+`` (``synthetic:train+extra/free_motion/16``).
An existing path wins over a library name or a ``+`` list of the same spelling.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from atp_warp.config import BadInput
from atp_warp.tasks.motions import library
from atp_warp.tasks.motions.clip import Clip, resample
from atp_warp.tasks.motions.importers import SUFFIXES, load_motion_file

SPLITS = ("train", "heldout")
HELDOUT_FRACTION = 0.2


def _folder_files(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.iterdir()
                   if p.is_file() and p.suffix.lower() in SUFFIXES and not p.name.startswith(".")
                   and p.name != "shape.npz")
    if not files:
        raise BadInput(f"{folder}: folder has no motion files ({', '.join(SUFFIXES)})")
    return files


def _resolve_one(spec: str, fps: float | None, clip_to_range: bool) -> list[Clip]:
    p = Path(spec)
    if p.is_dir():
        clips = [load_motion_file(f, clip_to_range) for f in _folder_files(p)]
    elif p.is_file():
        clips = [load_motion_file(p, clip_to_range)]
    elif library.is_library_spec(spec):
        return library.synthetic(spec, fps or library.DEFAULT_FPS)
    elif library.is_extra_spec(spec):
        return library.extra_clips(spec, fps or library.DEFAULT_FPS)
    else:
        raise BadInput(f"unknown motion {spec!r}: not a file, not a folder, and not a library name "
                       f"({library.LIBRARY}, {library.LIBRARY}/<family>, {library.LIBRARY}/<clip>, "
                       f"{library.EXTRA}/<family>/<n>)")
    return [resample(c, fps) for c in clips] if fps else clips


def resolve_motions(spec: str | os.PathLike | Iterable[str | os.PathLike], fps: float | None = None,
                    clip_to_range: bool = False, heldout_fraction: float = HELDOUT_FRACTION,
                    split_seed: int = 0) -> list[Clip]:
    """The clips a motion spec names (see module doc), validated; resampled to ``fps`` when given.

    clip_to_range: clip out-of-range angles instead of rejecting the file. heldout_fraction / split_seed: the
    split used by a ``:train`` / ``:heldout`` suffix. Unknown names, unreadable or invalid files ⇒ BadInput.
    """
    if not isinstance(spec, (str, os.PathLike)):
        specs = list(spec)
        if not specs:
            raise BadInput("no motion given")
        return [c for s in specs for c in resolve_motions(s, fps, clip_to_range, heldout_fraction, split_seed)]
    spec = os.fspath(spec)
    base, sep, tail = spec.rpartition(":")
    if "+" in spec and not Path(spec).exists() and not (sep and tail in SPLITS and Path(base).exists()):
        try:
            return resolve_motions(spec.split("+"), fps, clip_to_range, heldout_fraction, split_seed)
        except BadInput as e:
            raise BadInput(f"motion list {spec!r}: {e}") from None
    split = None
    if sep and tail in SPLITS and not Path(spec).exists():
        spec, split = base, tail
    if not spec:
        raise BadInput("empty motion spec")
    if split is not None and library.is_extra_spec(spec) and not Path(spec).exists():
        raise BadInput(f"{spec}:{split}: extra clips are outside the library's train / held-out split (drop "
                       f":{split}; they are for training beside synthetic:train)")
    clips = _resolve_one(spec, fps, clip_to_range)
    if split is not None:
        train, held = library.split_clips(clips, heldout_fraction, split_seed)
        clips = train if split == "train" else held
        if not clips:
            raise BadInput(f"{spec}:{split}: the split leaves no clips")
    return clips
