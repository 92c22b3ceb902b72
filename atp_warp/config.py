"""Paths and YAML configs: ``configs/`` holds the one source of truth for every parameter.

The project is installed editable (README), so ``configs/`` and ``assets/`` are found next to the package.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
ASSETS = ROOT / "assets"


class BadInput(ValueError):
    """Bad user input (file, config, flag): CLIs print its message as one line and exit 2 (CONTRACTS §4)."""


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """Load a YAML mapping; a missing or malformed file raises :class:`BadInput` naming it."""
    p = Path(path)
    if not p.is_file():
        raise BadInput(f"{p}: config file not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise BadInput(f"{p}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise BadInput(f"{p}: expected a mapping at the top level")
    return data


def load_config(name: str) -> dict[str, Any]:
    """``configs/<name>.yaml`` as a dict (name may contain a sub-folder, e.g. ``sweeps/paper``)."""
    if Path(name).suffix:  # a file name given where a config name is expected
        raise BadInput(f"config {name!r}: expected a config name under configs/ (e.g. {Path(name).stem!r}), "
                       "not a file")
    return load_yaml(CONFIGS / f"{name}.yaml")


def repo_relative(path: str | os.PathLike) -> str:
    """``path`` as results record it: a file inside the checkout relative to its root (a tracked file has that
    name on every clone), as given (a link inside the checkout keeps its own name) or once links are resolved;
    anything else as an absolute path, so the record does not depend on the directory it was run from."""
    p = Path(path).absolute()
    for q in (Path(os.path.normpath(p)), p.resolve()):
        try:
            return q.relative_to(ROOT).as_posix()
        except ValueError:
            pass
    return str(p.resolve())


def policy_label(path: str | os.PathLike | None) -> str:
    """How results name a policy option: ``"shipped"`` when none was given (assets/policy), else repo_relative."""
    return repo_relative(path) if path else "shipped"


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 hex digest of a file (the fingerprint results record of the policies they used)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def atomic_write(path: str | os.PathLike, data: bytes | str) -> None:
    """Write a file through a temp file and rename, so no half-written file is ever left (CONTRACTS §4)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the permissions open() would
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise



def yaml_choice(d: dict, key: str, choices: tuple[str, ...], src: str, default=None, prefix: str = "") -> str:
    """``d[key]`` (or ``default``) if it is one of ``choices``, else :class:`BadInput` naming ``src: prefix+key``."""
    v = d.get(key, default)
    if isinstance(v, bool) or v not in choices:
        raise BadInput(f"{src}: {prefix}{key} must be {' or '.join(choices)}, got {v!r}")
    return v


def yaml_bool(d: dict, key: str, src: str, default: bool, prefix: str = "") -> bool:
    """``d[key]`` (or ``default``) if it is a YAML boolean, else :class:`BadInput` naming ``src: prefix+key``."""
    v = d.get(key, default)
    if not isinstance(v, bool):
        raise BadInput(f"{src}: {prefix}{key} must be true or false, got {v!r}")
    return v
