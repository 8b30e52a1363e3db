"""The learners' collective: a ring all-reduce among the learners of one node (torch.distributed's
gloo), with membership that can change while the run goes on.

Every learner holds a full replica and applies the same reduced gradient, so per update each
moves about 2 x the gradient's bytes whatever the number of learners, and the parameter owner
moves none (`pabal.roles.reducing`). Everything listens on the loopback interface only: the
rendezvous store (a `TCPStore` in the parameter owner's process, on a socket this module binds)
and gloo's pairs, so the collective opens no port that leaves the node.

A collective never blocks longer than its `timeout_s`: a member that dies makes the others'
operation fail at once (its sockets close), one that is stopped makes it time out. Either way
the member sees False, leaves, and the group is formed anew (`GroupCoordinator`).
"""

from __future__ import annotations

import contextlib
import datetime
import io
import os
import socket
from typing import Any, Protocol

import torch
import torch.distributed as dist

LOOPBACK = "127.0.0.1"


class Collective(Protocol):
    """One learner's membership in a reducing group."""

    rank: int
    size: int

    def join(self, port: int, prefix: str, rank: int, size: int) -> bool:
        """Form the group `prefix` of `size` members as `rank`; False if it could not form."""

    def all_reduce(self, tensor: torch.Tensor) -> bool:
        """Sum `tensor` over the group in place; False (and out of the group) on any failure."""

    def broadcast_state(self, state: dict[str, Any] | None) -> dict[str, Any] | None:
        """Rank 0's `state` on every member (None on failure)."""

    def leave(self) -> None: ...


class SoloCollective:
    """A group of one (single-process mode, or a cluster with one learner): nothing to reduce."""

    rank, size = 0, 1

    def join(self, port: int, prefix: str, rank: int, size: int) -> bool:
        return rank == 0 and size == 1

    def all_reduce(self, tensor: torch.Tensor) -> bool:
        return True

    def broadcast_state(self, state: dict[str, Any] | None) -> dict[str, Any] | None:
        return state

    def leave(self) -> None:
        return None


class GlooCollective:
    """torch.distributed's gloo backend on loopback, one process group per formation.

    With `shared_numel`, sums of up to that many floats go through shared memory instead of
    gloo's TCP ring: every member writes its vector into its slot of one mapped file, sums its
    1/n of the slots into the result, and reads the whole result, with gloo only for the two
    barriers between (which fail as any gloo operation does). On this machine that is about a
    third of the ring's time for the 1.7 MB a DSAC round reduces (docs/scaling.md)."""

    def __init__(
        self, timeout_s: float, store: dist.Store | None = None, shared_numel: int = 0
    ) -> None:
        self.timeout = datetime.timedelta(seconds=timeout_s)
        self._own_store = store  # the rendezvous host's own store (the owner's process)
        self._group: Any = None
        self.rank, self.size = 0, 0
        self.shared_numel = shared_numel
        self._slots: torch.Tensor | None = None  # (size + 1) x shared_numel: slots, result
        self._flag = torch.zeros(1)

    def join(self, port: int, prefix: str, rank: int, size: int) -> bool:
        self.leave()
        try:
            store = self._own_store or dist.TCPStore(
                LOOPBACK, port, is_master=False, timeout=self.timeout, wait_for_workers=False
            )
            # torch's stubs name it Options; at run time that is Backend.Options, this _Options.
            options = dist.ProcessGroupGloo._Options()  # type: ignore[attr-defined]
            options._devices = [dist.ProcessGroupGloo.create_device(hostname=LOOPBACK)]
            options._timeout = self.timeout
            self._group = dist.ProcessGroupGloo(
                dist.PrefixStore(prefix, store), rank, size, options
            )
        except (RuntimeError, ValueError) as exc:  # DistError subclasses RuntimeError
            print(
                f"collective: could not form {prefix} as {rank}/{size}: {_short(exc)}", flush=True
            )
            return False
        self.rank, self.size = rank, size
        if self.shared_numel:
            return self._map_shared(f"{prefix}-{port}")
        return True

    def _map_shared(self, name: str) -> bool:
        """One file in /dev/shm per group, readable by this user only, unlinked as soon as
        every member has mapped it (nothing is left behind, whoever dies when)."""
        path = f"/dev/shm/pabal-{os.getuid()}-{name.replace('/', '-')}"
        if self.rank == 0:
            os.close(os.open(path, os.O_CREAT | os.O_RDWR, 0o600))
        if not self._run(lambda g: g.allreduce([self._flag])):
            return False
        try:
            numel = (self.size + 1) * self.shared_numel
            flat = torch.from_file(path, shared=True, size=numel, dtype=torch.float32)
        except RuntimeError as exc:
            print(f"collective: no shared memory ({_short(exc)}): reducing over gloo", flush=True)
            flat = None
        failed = torch.tensor([float(flat is None)])  # all use it, or none does
        mapped = self._run(lambda g: g.allreduce([failed]))
        if self.rank == 0:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
        if mapped and flat is not None and failed.item() == 0:
            self._slots = flat.view(self.size + 1, self.shared_numel)
        return mapped

    def all_reduce(self, tensor: torch.Tensor) -> bool:
        n = tensor.numel()
        if self._slots is None or n > self.shared_numel or tensor.device.type != "cpu":
            return self._run(lambda g: g.allreduce([tensor]))
        slots, result = self._slots[: self.size, :n], self._slots[self.size, :n]
        slots[self.rank].copy_(tensor)
        if not self._run(lambda g: g.allreduce([self._flag])):  # every slot written
            return False
        chunk = -(-n // self.size)
        mine = slice(self.rank * chunk, min(n, (self.rank + 1) * chunk))
        torch.sum(slots[:, mine], 0, out=result[mine])
        if not self._run(lambda g: g.allreduce([self._flag])):  # every chunk summed
            return False
        tensor.copy_(result)
        return True

    def broadcast_state(self, state: dict[str, Any] | None) -> dict[str, Any] | None:
        """torch.save bytes, length first: the state's layout need not be known in advance."""
        data = _to_bytes(state) if self.rank == 0 else b""
        length = torch.tensor([len(data)], dtype=torch.int64)
        if not self._run(lambda g: g.broadcast([length])):
            return None
        buffer = (
            torch.frombuffer(bytearray(data), dtype=torch.uint8)
            if self.rank == 0
            else torch.empty(int(length), dtype=torch.uint8)
        )
        if not self._run(lambda g: g.broadcast([buffer])):
            return None
        if self.rank == 0:
            return state
        return torch.load(io.BytesIO(buffer.numpy().tobytes()), weights_only=True)

    def leave(self) -> None:
        """Drop the group; a pending operation has ended by then (it failed or timed out)."""
        self._group = None
        self._slots = None
        self.rank, self.size = 0, 0

    def _run(self, start: Any) -> bool:
        if self._group is None:
            return False
        try:
            start(self._group).wait()
        except RuntimeError as exc:
            print(f"collective: left the group: {_short(exc)}", flush=True)
            self.leave()
            return False
        return True


class StoreHost:
    """The rendezvous store, served from a socket bound to loopback (so it never listens on
    another interface), in the process that forms the groups."""

    def __init__(self, timeout_s: float) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.bind((LOOPBACK, 0))
        listener.listen(64)
        self.port = listener.getsockname()[1]
        # The store owns the socket from here: were Python to close it first (at exit), the
        # store's thread would abort the process.
        self.store = dist.TCPStore(
            LOOPBACK,
            self.port,
            is_master=True,
            master_listen_fd=listener.detach(),
            wait_for_workers=False,
            timeout=datetime.timedelta(seconds=timeout_s),
        )


def _to_bytes(state: dict[str, Any] | None) -> bytes:
    out = io.BytesIO()
    torch.save(state, out)
    return out.getvalue()


def _short(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:160]
