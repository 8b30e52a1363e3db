"""Starting, reloading and closing SUMO through libsumo (in-process) or TraCI (a subprocess).

libsumo holds one simulation per process, so a second env that asks for it gets a clear error
instead of silently sharing (and corrupting) the first env's simulation; TraCI connections are
labelled and can run side by side, and TraCI is the only way to drive sumo-gui.
"""

from __future__ import annotations

import contextlib
import functools
import io
import itertools
import os
import threading
import weakref
from importlib import metadata
from typing import Any

from pabal.env.network import sumo_home

BACKENDS = ("libsumo", "traci")

_lock = threading.Lock()
_libsumo_owner: weakref.ref[SumoSession] | None = None
_labels = itertools.count()


class SumoError(RuntimeError):
    """SUMO failed or was misused; the message says what to do."""


@functools.cache
def check_one_release() -> None:
    """libsumo and eclipse-sumo (the sumo and netconvert binaries) must be one SUMO release:
    two releases simulate the same scene differently, so the evaluator's TraCI env would
    disagree with the actors' libsumo env without a word."""
    try:
        ours = {name: metadata.version(name) for name in ("libsumo", "eclipse-sumo")}
    except metadata.PackageNotFoundError:
        return  # a SUMO installed otherwise (SUMO_HOME): nothing to compare
    releases = {".".join(v.split(".")[:2]) for v in ours.values()}
    if len(releases) > 1:
        found = ", ".join(f"{name} {v}" for name, v in ours.items())
        raise SumoError(
            f"{found}: two SUMO releases, which simulate differently; install one release of "
            f"both, e.g. pip install 'libsumo=={ours['libsumo']}' "
            f"'eclipse-sumo=={ours['libsumo']}'"
        )


class SumoSession:
    """One SUMO simulation. `api` exposes the TraCI domains (`api.vehicle`, `api.simulation`...)
    identically for both backends."""

    def __init__(self, args: list[str], backend: str = "libsumo", gui: bool = False) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if gui and backend != "traci":
            raise ValueError("sumo-gui runs only with backend='traci'")
        check_one_release()
        self.backend = backend
        self.name = f"pabal-{os.getpid()}-{next(_labels)}"
        binary = str(sumo_home() / "bin" / ("sumo-gui" if gui else "sumo"))
        if backend == "libsumo":
            self.api: Any = self._start_libsumo(binary, args)
        else:
            import traci

            # traci prints " Retrying in 1 seconds" while SUMO starts listening; failures raise.
            with contextlib.redirect_stdout(io.StringIO()):
                traci.start([binary, *args], label=self.name)
            self.api = traci.getConnection(self.name)

    def _start_libsumo(self, binary: str, args: list[str]) -> Any:
        """Start libsumo, or fail clearly if another live session holds it. A simulation left
        running by a session that was garbage-collected without `close()` is closed first."""
        global _libsumo_owner
        import libsumo

        with _lock:
            owner = _libsumo_owner() if _libsumo_owner is not None else None
            if owner is not None and owner.api is not None:
                raise SumoError(
                    "libsumo runs one simulation per process and it is already in use by "
                    f"{owner.name}. Close that env first, run each env in its own process "
                    "(e.g. gymnasium's AsyncVectorEnv), or pass backend='traci'."
                )
            if libsumo.simulation.isLoaded():
                if _libsumo_owner is None:
                    raise SumoError(
                        "libsumo runs one simulation per process and this process already runs "
                        "one outside pabal; close it or pass backend='traci'."
                    )
                libsumo.close()
            libsumo.start([binary, *args])
            _libsumo_owner = weakref.ref(self)
        return libsumo

    def load(self, args: list[str]) -> None:
        """Restart the simulation in place with new arguments (e.g. a new seed); fast, since
        the process and the loaded libraries are reused."""
        self.api.load(args)

    def close(self) -> None:
        global _libsumo_owner
        if self.api is None:
            return
        try:
            self.api.close()
        finally:
            if self.backend == "libsumo":
                with _lock:
                    _libsumo_owner = None
            self.api = None
