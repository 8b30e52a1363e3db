"""Stop requests from SIGINT/SIGTERM, safe to check from any loop.

A signal handler runs between two bytecodes of the main thread, possibly while that thread
holds a lock; so the handler only stores the signal number (no Event, no lock, no I/O).
"""

from __future__ import annotations

import signal


class StopRequest:
    """Truthy once SIGINT or SIGTERM has arrived; `signum` says which came first."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)) -> None:
        self.signum: int | None = None
        self._previous = {sig: signal.signal(sig, self._handle) for sig in signals}

    def restore(self) -> None:
        """Put back the handlers that were there before."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, _frame: object) -> None:
        if self.signum is None:
            self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None
