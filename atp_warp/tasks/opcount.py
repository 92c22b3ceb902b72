"""Counts the torch operators a block of code dispatches (views and allocations left out): on a GPU each one is
a separate short kernel, which is what the imitation env's step pays for at small world counts (issue 10.1).
Used by ``bench/env_ops.py`` and the env-step test; a count, not a time, so it is the same on any machine.

    with TorchOpCounter() as c:
        env.step(actions)
    c.total, c.ops  # number of ops, {name: count}
"""

from __future__ import annotations

from torch.utils._python_dispatch import TorchDispatchMode

FREE = frozenset({"view", "_unsafe_view", "slice", "select", "expand", "alias", "unsqueeze", "squeeze", "t",
                  "transpose", "detach", "as_strided", "permute", "lift_fresh", "empty", "empty_strided"})
"""Operators that launch no kernel (views, aliasing, uninitialised allocations): not counted."""


class TorchOpCounter(TorchDispatchMode):
    """Counts every dispatched torch operator not in ``FREE``, by name."""

    def __init__(self):
        super().__init__()
        self.ops: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.ops.values())

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if name not in FREE:
            self.ops[name] = self.ops.get(name, 0) + 1
        return func(*args, **(kwargs or {}))
