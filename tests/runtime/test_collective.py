"""The learners' collective on real processes: gloo on loopback, with and without the shared
memory path; every member gets the same sum, and nothing is left in /dev/shm."""

from __future__ import annotations

import glob
import multiprocessing as mp
import os

import pytest
import torch

from pabal.transport.collective import GlooCollective, StoreHost

SIZES = [7, 1000, 300_001]  # below, at and above nothing in particular: odd chunks too


def member(rank: int, size: int, port: int, shared: int, out) -> None:
    collective = GlooCollective(timeout_s=20.0, shared_numel=shared)
    assert collective.join(port, "t/1", rank, size)
    sums = []
    for n in SIZES:
        x = torch.arange(n, dtype=torch.float32) * (rank + 1)
        assert collective.all_reduce(x)
        sums.append(x)
    state = collective.broadcast_state({"v": torch.tensor([rank])} if rank == 0 else None)
    out[rank] = (sums, int(state["v"]))
    collective.leave()


@pytest.mark.parametrize("shared", [0, 400_000], ids=["gloo", "shared-memory"])
@pytest.mark.parametrize("size", [2, 3])
def test_every_member_gets_the_same_sum(shared, size):
    host = StoreHost(20.0)
    ctx = mp.get_context("spawn")
    out = ctx.Manager().dict()
    procs = [
        ctx.Process(target=member, args=(r, size, host.port, shared, out)) for r in range(size)
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert all(p.exitcode == 0 for p in procs)
    factor = sum(range(1, size + 1))
    for rank in range(size):
        sums, broadcast = out[rank]
        assert broadcast == 0  # rank 0's state
        for n, got in zip(SIZES, sums, strict=True):
            assert torch.equal(got, torch.arange(n, dtype=torch.float32) * factor), (rank, n)
            assert torch.equal(got, out[0][0][SIZES.index(n)])  # bit for bit the same
    assert not glob.glob(f"/dev/shm/pabal-{os.getuid()}-t-1-*")
