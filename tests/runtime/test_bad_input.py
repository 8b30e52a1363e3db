"""Malformed messages on every key of a running cluster: dropped, counted, nothing crashes."""

from __future__ import annotations

import signal
import time

import msgpack
import numpy as np
import pytest
import torch

from pabal.checkpoint import load_latest
from pabal.messages import GradientMessage, TransitionChunk, WeightsMessage
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config
from pabal.wire import encode

from .test_cluster import cluster_file, heartbeats, launch

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

RUN = "c"


def malformed(rng: np.random.Generator) -> list[bytes]:
    """One of each kind of bad payload."""
    good = encode(WeightsMessage(0, 1, {"policy": np.ones(4, np.float32)}), RUN, "evil", 0)
    envelope = msgpack.unpackb(good)
    wrong_schema = msgpack.packb({**envelope, "v": 999})
    other_run = encode(WeightsMessage(0, 1, {"policy": np.ones(4, np.float32)}), "not-c", "evil", 0)
    nan = encode(
        WeightsMessage(0, 10**6, {"policy": np.full(4, np.nan, np.float32)}), RUN, "evil", 0
    )
    huge = msgpack.packb(
        {
            **envelope,
            "body": {
                "version": 1,
                "groups": {"policy": {"dtype": "<f4", "shape": [1 << 30], "data": b"\x00" * 8}},
            },
        }
    )
    return [
        rng.bytes(int(rng.integers(1, 300))),
        good[: len(good) // 2],
        wrong_schema,
        other_run,
        nan,
        huge,
    ]


def wrong_shapes() -> list[tuple[Channel, int | None, object]]:
    """Well-formed messages whose shapes do not fit the receiving role."""
    bad_chunk = TransitionChunk(
        0,
        *(np.zeros((2, 99), np.float32) for _ in range(2)),
        np.zeros(2, np.float32),
        np.zeros((2, 99), np.float32),
        np.zeros(2, np.uint8),
        np.zeros(2, np.uint8),
    )
    bad_grad = GradientMessage(
        0, 0, 0, np.ones(7, np.float32), None, None, np.ones(1, np.float32), {}
    )
    huge_grad = GradientMessage(
        0, 0, 0, np.full(7, 1e30, np.float32), None, None, np.ones(1, np.float32), {}
    )
    bad_weights = WeightsMessage(2**62, 10**9, {"policy": np.ones(3, np.float32)})
    return [
        (Channel.TRANSITIONS, 0, bad_chunk),
        (Channel.GRADIENTS, None, bad_grad),
        (Channel.GRADIENTS, None, huge_grad),
        (Channel.WEIGHTS, None, bad_weights),
        (Channel.POLICY, None, bad_weights),
    ]


def test_malformed_messages_are_rejected_and_counted(tmp_path):
    path, endpoint = cluster_file(tmp_path, updates=100_000)
    proc = launch(path)
    rng = np.random.default_rng(0)
    evil = ZenohTransport(session_config("client", connect=[endpoint]), run=RUN, sender="evil")
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            before = heartbeats(endpoint, 1.5)
            if before.get(("owner", 0)) and before[("owner", 0)].counters.get("updates", -1) > 10:
                break
        targets = [
            keys.key(RUN, ch, i)
            for ch, i in [
                (Channel.TRANSITIONS, 0),
                (Channel.GRADIENTS, None),
                (Channel.WEIGHTS, None),
                (Channel.POLICY, None),
                (Channel.EPISODES, None),
                (Channel.EVAL, None),
                (Channel.CONTROL, None),
            ]
        ] + [keys.heartbeat(RUN, "owner", 0)]
        sent = 0
        for _ in range(40):
            for key in targets:
                for payload in malformed(rng):
                    evil._publisher(key, Channel.EPISODES).put(payload)
                    sent += 1
            for channel, index, message in wrong_shapes():
                evil.publish(channel, message, index)
                sent += 1
            for payload in malformed(rng):  # and at the buffer's queryable
                evil.session.get(keys.key(RUN, Channel.BATCH, 0), payload=payload, timeout=0.5)
                sent += 1
            time.sleep(0.02)
        time.sleep(3)
        after = heartbeats(endpoint, 2.0)
        assert set(after) == set(before), "every process still reports"
        assert all(hb.pid == before[k].pid for k, hb in after.items()), "nobody restarted"
        total_rejected = sum(
            v for hb in after.values() for name, v in hb.counters.items() if "rejected" in name
        )
        assert total_rejected >= 40 * 6, after
        assert after[("buffer", 0)].counters["rejected"] >= 40
        assert after[("owner", 0)].counters["rejected"] >= 80
        assert after[("owner", 0)].counters.get("updates", -1) > before[("owner", 0)].counters.get(
            "updates", -1
        )
        print(f"sent {sent} malformed messages; rejected {total_rejected:.0f}")
    finally:
        evil.close()
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
    state = load_latest(tmp_path / "runs" / "c" / "checkpoints")
    assert all(torch.isfinite(w).all() for w in state["owner"]["weights"].values())
