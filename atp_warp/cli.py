"""Shared CLI plumbing: one error line and exit 2 on bad input (CONTRACTS §4)."""

from __future__ import annotations

import argparse
import functools
import sys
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
