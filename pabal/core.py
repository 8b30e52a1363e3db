"""The small interfaces every role implements, whether it runs in one process or many.

Single-process mode and the distributed runtime drive the same role objects through these
methods; only the transport underneath differs.
"""

from __future__ import annotations

from typing import Any, Protocol


class Role(Protocol):
    """One unit of work per call; returns whether it did anything (so a loop can back off)."""

    def step(self) -> bool: ...


class VariableSource(Protocol):
    """Something that holds the current weights (the parameter owner)."""

    def get_variables(self, groups: tuple[str, ...]) -> Any: ...


class Saveable(Protocol):
    """State that survives a restart, as plain tensors, arrays and numbers (never pickled code)."""

    def save(self) -> dict[str, Any]: ...

    def restore(self, state: dict[str, Any]) -> None: ...
