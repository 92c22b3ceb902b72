"""Shared CLI plumbing: one error line and exit 2 on bad input (CONTRACTS §4)."""

from __future__ import annotations

import argparse
import functools
import math
import sys
from pathlib import Path
from typing import Callable

from atp_warp.config import BadInput


def guarded(main: Callable[..., int | None]) -> Callable[..., int]:
    """Wrap a CLI ``main``: :class:`BadInput` ⇒ one line on stderr and exit code 2."""

    @functools.wraps(main)
    def wrapper(*args, **kwargs) -> int:
        try:
            return int(main(*args, **kwargs) or 0)
        except BadInput as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return wrapper


class Parser(argparse.ArgumentParser):
    """argparse whose usage errors are bad input too: :class:`BadInput` (one line, exit 2 under :func:`guarded`)."""

    def error(self, message: str):
        raise BadInput(f"{self.prog}: {message}")


def parse_key_values(items, flag: str) -> dict:
    """``KEY=VALUE`` flags (``--set``, ``--task-set``, ``--gain``) as a dict; VALUE is read as YAML, and a number
    YAML 1.1 leaves a string (``1e-4``) becomes a float. A malformed item is :class:`BadInput`."""
    import yaml

    out = {}
    for item in items or []:
        k, sep, v = item.partition("=")
        if not sep or not k:
            raise BadInput(f"{flag} {item!r}: expected KEY=VALUE")
        value = yaml.safe_load(v)
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                pass
        out[k] = value
    return out


def _checked(text: str, kind, ok, what: str):
    """``kind(text)`` if ``ok`` of it, else argparse's usage error saying it must be ``what``."""
    try:
        x = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not ok(x):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return x


def positive_number(text: str) -> float:
    """argparse ``type=``: a finite number > 0 (NaN, inf, 0 and negatives are a usage error)."""
    return _checked(text, float, lambda x: math.isfinite(x) and x > 0, "a finite number > 0")


def positive_int(text: str) -> int:
    """argparse ``type=``: an integer >= 1."""
    return _checked(text, int, lambda n: n >= 1, "an integer >= 1")


def out_file(path, flag: str, suffix: str | None = None) -> None:
    """Refuse an output *file* path that is an existing folder, or (``suffix``, e.g. ``".png"``) one whose name does
    not end in the format that will be written (checked before any work, so nothing is done for a result that
    cannot be written)."""
    if path is None:
        return
    if Path(path).is_dir():
        raise BadInput(f"{flag} {path}: is a folder; give a file path")
    if suffix is not None and Path(path).suffix.lower() != suffix:
        raise BadInput(f"{flag} {path}: writes {suffix[1:].upper()}; give a file name ending in {suffix}")


def out_dir(path, flag: str) -> None:
    """Refuse an output *folder* path that is an existing file."""
    if path is not None and Path(path).exists() and not Path(path).is_dir():
        raise BadInput(f"{flag} {path}: is a file; give a folder")


def torch_device(text: str) -> str:
    """argparse ``type=``: ``cpu``, ``cuda`` or ``cuda:N`` (a typo such as ``gpu`` would otherwise run on the CPU)."""
    head, colon, index = text.partition(":")
    if text == "cpu" or (head == "cuda" and (not colon or index.isdigit())):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: expected cpu, cuda or cuda:N")
