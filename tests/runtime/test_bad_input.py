"""10,000 malformed messages on every key of a running cluster, and every one accounted for.

Each payload is published with congestion control BLOCK, so neither Zenoh nor the router may
drop it, and every process subscribed to its key must count it exactly once, as
`rejected/<channel>` and `wire_error/<reason>`: when it does not decode, or decodes to what no
process of the run could send (`wire_error/meaning`: wrong shapes, an unknown command).
Workers report their counters in heartbeats; the launcher, which sends none, in the line its
transport prints on closing.

Well-formed envelopes also carry forged sequence numbers: replays and jumps of 2^40 and 2^62
are refused (`wire_error/sequence`), never counted as losses, and a plausible jump counts
exactly the messages it skips as `gaps/<channel>`. On channels whose publishers block, where
genuine traffic loses nothing, every gap counter must be exactly that.
"""

from __future__ import annotations

import json
import math
import re
import signal
import time
from collections import Counter
from typing import Any

import msgpack
import numpy as np
import pytest
import torch
import zenoh

from pabal import builder
from pabal.checkpoint import load_latest
from pabal.config import load_config
from pabal.messages import (
    SCHEMA_VERSION,
    BatchRequest,
    Control,
    EpisodeMessage,
    EvalMessage,
    FlowMessage,
    Gradients,
    Heartbeat,
    Scope,
    TransitionChunk,
    WeightsMessage,
)
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.channels import CHANNELS, DROPPABLE
from pabal.transport.sequences import SequenceTracker, Verdict
from pabal.transport.zenoh_transport import session_config
from pabal.wire import MAX_ARRAY_BYTES, WIRE_TYPES, WireError, check_meaning, decode, encode

from .test_cluster import cluster_file, heartbeats, launch

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

RUN = "c"
TOTAL = 10_000
Proc = tuple[str, int]
LAUNCHER: Proc = ("launcher", 0)
WORKERS: list[Proc] = [
    ("owner", 0),
    ("evaluator", 0),
    ("buffer", 0),
    ("learner", 0),
    ("learner", 1),
    ("actor", 0),
]
# Learner 0 runs in the owner's process on the owner's model: it hears no weights, and the
# process's transport counts travel in the owner's heartbeats.
HOSTED: Proc = ("learner", 0)
PROCESSES = [p for p in WORKERS if p != HOSTED]
BATCH_KEY = keys.key(RUN, Channel.BATCH, 0)
QUERY_WINDOW = 16  # outstanding batch queries, well under the buffer's PENDING_QUERIES
COUNTED = ("rejected/", "wire_error/", "dropped/")
# Channels whose publishers block: genuine traffic leaves no gap in their sequences.
LOSSLESS_GAPS = tuple(f"gaps/{c.value}" for c in Channel if c not in DROPPABLE)

# Who hears each key in cluster_file's topology (one actor and buffer, two learners). The batch
# key is queried, not published; the buffer answers.
HEARD_BY: dict[str, tuple[Channel, list[Proc]]] = {
    keys.key(RUN, Channel.TRANSITIONS, 0): (Channel.TRANSITIONS, [("buffer", 0)]),
    BATCH_KEY: (Channel.BATCH, [("buffer", 0)]),
    keys.key(RUN, Channel.GRADIENTS): (Channel.GRADIENTS, [("owner", 0)]),
    keys.key(RUN, Channel.WEIGHTS, 1): (Channel.WEIGHTS, [("learner", 1)]),
    keys.key(RUN, Channel.POLICY): (Channel.POLICY, [("actor", 0), ("evaluator", 0)]),
    keys.key(RUN, Channel.EPISODES): (Channel.EPISODES, [LAUNCHER]),
    keys.key(RUN, Channel.EVAL): (Channel.EVAL, [LAUNCHER]),
    keys.key(RUN, Channel.FLOW): (Channel.FLOW, [("actor", 0)]),
    keys.heartbeat(RUN, "buffer", 0): (Channel.HEARTBEAT, [LAUNCHER]),
    keys.heartbeat(RUN, "owner", 0): (Channel.HEARTBEAT, [LAUNCHER]),
    keys.key(RUN, Channel.CONTROL): (Channel.CONTROL, [*PROCESSES, LAUNCHER]),
}


def chunk(n: int, obs_dim: int = 3, rewards: int | None = None) -> TransitionChunk:
    obs, flags = np.zeros((n, obs_dim), np.float32), np.zeros(n, np.uint8)
    reward = np.zeros(n if rewards is None else rewards, np.float32)
    return TransitionChunk(0, obs, np.zeros((n, 1), np.float32), reward, obs, flags, flags)


def gradient(critic: int, policy: int | None = None) -> Gradients:
    ones = np.ones(max(critic, policy or 0), np.float32)
    head = None if policy is None else ones[:policy]
    return Gradients(0, 0, 0, 0, 256, ones[:critic], head, None, ones[:1], {"loss": 1.0})


# A well-formed message per channel: what each kind of damage starts from.
EXAMPLES: dict[Channel, Any] = {
    Channel.TRANSITIONS: chunk(2),
    Channel.BATCH: BatchRequest(32),
    Channel.GRADIENTS: gradient(4),
    Channel.WEIGHTS: WeightsMessage(0, 1, {"policy": np.ones(4, np.float32)}),
    Channel.POLICY: WeightsMessage(0, 1, {"policy": np.ones(4, np.float32)}),
    Channel.EPISODES: EpisodeMessage(0, 1, 1.0, 1),
    Channel.EVAL: EvalMessage(1, (1.0,), 1.0),
    Channel.FLOW: FlowMessage(0, 1),
    Channel.HEARTBEAT: Heartbeat("buffer", 0, "h", 1, "running", 1.0, 0, {"accepting": 1.0}),
    Channel.CONTROL: Control("noop"),
}
# Well-formed messages whose shapes do not fit the receiving role. The weights look newer
# than any owner's, so that a role would load them if they were delivered.
MISFIT_WEIGHTS = WeightsMessage(2**62, 1, {"policy": np.ones(3, np.float32)})
MISFITS: dict[Channel, list[Any]] = {
    Channel.TRANSITIONS: [chunk(2, obs_dim=99), chunk(2, rewards=3)],
    Channel.GRADIENTS: [gradient(7), gradient(4, policy=3)],  # the owner's critic is larger
    Channel.WEIGHTS: [MISFIT_WEIGHTS],
    Channel.POLICY: [MISFIT_WEIGHTS],
}


def _poison(value: Any) -> bool:
    """Make the first float or float32 array inside a decoded body NaN; False if it has none."""
    items = value.items() if isinstance(value, dict) else enumerate(value)
    for k, v in items:
        if isinstance(v, float):
            value[k] = math.nan
            return True
        if isinstance(v, dict) and v.get("dtype") == "<f4" and v["data"]:
            v["data"] = np.full(len(v["data"]) // 4, np.nan, np.float32).tobytes()
            return True
        if isinstance(v, dict | list) and _poison(v):
            return True
    return False


def _first_array(value: Any) -> dict | None:
    if not isinstance(value, dict | list):
        return None
    if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"}:
        return value
    children = value.values() if isinstance(value, dict) else value
    return next((a for c in children if (a := _first_array(c)) is not None), None)


def damaged(rng: np.random.Generator, channel: Channel) -> list[bytes]:
    """One payload of each kind of damage that `channel`'s message type admits."""
    example = EXAMPLES[channel]
    good = encode(example, RUN, "evil", 0)
    envelope = msgpack.unpackb(good)
    other = rng.choice(sorted(set(WIRE_TYPES) - {type(example).__name__}))
    out = [
        rng.bytes(int(rng.integers(0, 300))),
        good[: int(rng.integers(0, len(good)))],  # truncated
        msgpack.packb({**envelope, "v": SCHEMA_VERSION + 1}),
        msgpack.packb({**envelope, "run": "another-run"}),
        msgpack.packb({**envelope, "type": str(other)}),
        msgpack.packb({**envelope, "body": {**envelope["body"], "extra": 0}}),
    ]
    nan, huge = msgpack.unpackb(good), msgpack.unpackb(good)
    if _poison(nan["body"]):
        out.append(msgpack.packb(nan))
    array = _first_array(huge["body"])
    if array is not None:  # claims 2**30 elements, carries a few bytes
        array["shape"] = [1 << 30]
        out.append(msgpack.packb(huge))
    return out


def too_large() -> bytes:
    """A transition chunk whose observations exceed the wire's largest array."""
    envelope = msgpack.unpackb(encode(chunk(2), RUN, "evil", 0))
    n = MAX_ARRAY_BYTES // 4 + 1
    envelope["body"]["obs"] = {"dtype": "<f4", "shape": [n], "data": bytes(4 * n)}
    return msgpack.packb(envelope)


# Forged sequence numbers, after a first message at 0: a plausible jump (4 lost), two that no
# sender could make, and (in every later round) replays of all of them.
FORGED_SEQS = (5, 2**40, 2**62)


def forged(channel: Channel) -> list[bytes]:
    """Well-formed envelopes from "evil": misfits where the channel has them (so that nothing
    that gets through trains anyone), the harmless example elsewhere, at seq 0 then
    FORGED_SEQS."""
    bodies = MISFITS.get(channel, [EXAMPLES[channel]])
    out = [encode(m, RUN, "evil", 0) for m in bodies]
    return out + [encode(bodies[0], RUN, "evil", seq) for seq in FORGED_SEQS]


def storm(rng: np.random.Generator, total: int) -> list[tuple[str, bytes]]:
    """`total` (key, payload) pairs: rounds of every kind of damage on every key, misfits and
    forged sequence numbers."""
    plan = [(keys.key(RUN, Channel.TRANSITIONS, 0), too_large())]
    while len(plan) < total:
        for key, (channel, _) in HEARD_BY.items():
            plan += [(key, p) for p in damaged(rng, channel)]
            plan += [(key, p) for p in forged(channel)]
    return plan[:total]


def reason(
    payload: bytes, key: str, channel: Channel, sequences: SequenceTracker, scope: Scope
) -> tuple[str | None, int]:
    """Why a subscriber with `sequences` refuses `payload` on `key` (None when it delivers it),
    and the messages a gap in its sequence number says were lost. Queries (the batch key) are
    answered, not sequenced."""
    try:
        envelope = decode(payload, CHANNELS[channel].message, RUN)
        check_meaning(channel, envelope.body, scope)
    except WireError as exc:
        return exc.reason, 0
    if key == BATCH_KEY:
        return None, 0
    verdict, missing = sequences.check(envelope.sender, key, envelope.seq, now=0.0)
    return (None, missing) if verdict in (Verdict.NEXT, Verdict.GAP) else ("sequence", 0)


def account(plan: list[tuple[str, bytes]], scope: Scope) -> dict[Proc, Counter[str]]:
    """What each process must count."""
    exact: dict[Proc, Counter[str]] = {p: Counter() for p in [*WORKERS, LAUNCHER]}
    sequences = {p: SequenceTracker() for p in exact}
    for key, payload in plan:
        channel, procs = HEARD_BY[key]
        for proc in procs:
            why, lost = reason(payload, key, channel, sequences[proc], scope)
            if lost and channel not in DROPPABLE:
                exact[proc][f"gaps/{channel.value}"] += lost
            if why is not None:
                exact[proc].update([f"rejected/{channel.value}", f"wire_error/{why}"])
    return exact


def tally(counters: dict[str, float]) -> Counter[str]:
    """The counters `account` predicts, as a process reports them."""
    return Counter({k: int(v) for k, v in counters.items() if exactly_counted(k) and v})


def exactly_counted(name: str) -> bool:
    return name.startswith(COUNTED) or name in LOSSLESS_GAPS


def publish(session: zenoh.Session, plan: list[tuple[str, bytes]]) -> None:
    """Put every payload reliably; send batch payloads as queries, a window at a time."""
    pubs = {
        key: session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        for key in HEARD_BY
        if key != BATCH_KEY
    }
    pending: list[Any] = []
    for key, payload in plan:
        if key != BATCH_KEY:
            pubs[key].put(payload)
            continue
        pending.append(session.get(BATCH_KEY, payload=payload, timeout=30.0))
        if len(pending) >= QUERY_WINDOW:
            for _ in pending.pop(0):  # until the buffer's (error) reply ends the query
                pass
    for handler in pending:
        for _ in handler:
            pass
    for pub in pubs.values():
        pub.undeclare()


def counted_as_expected(beats: dict, exact: dict[Proc, Counter[str]]) -> bool:
    return all(p in beats and tally(beats[p].counters) == exact[p] for p in WORKERS)


def launcher_counts(out: str) -> Counter[str]:
    match = re.search(r"^launcher-\S+: .*?(\{.*\})$", out, re.MULTILINE)
    counts = json.loads(match.group(1)) if match else {}
    return Counter({k: v for k, v in counts.items() if exactly_counted(k)})


def updates(beats: dict) -> float:
    return beats[("owner", 0)].counters.get("updates", -1)


def training(beats: dict) -> bool:
    """Every worker past start-up (its subscriptions declared), and the owner updating."""
    running = set(WORKERS) == {p for p, hb in beats.items() if hb.state == "running"}
    return running and updates(beats) > 10


def test_malformed_message_storm_is_counted_exactly(tmp_path):
    path, endpoint = cluster_file(tmp_path, updates=100_000, topology={"learners": 2})
    plan = storm(np.random.default_rng(0), TOTAL)
    exact = account(plan, builder.scope(load_config(path)))
    assert all(exact[p]["wire_error/meaning"] for p in WORKERS if p != ("learner", 0)), exact
    proc = launch(path)
    session = zenoh.open(session_config("client", connect=[endpoint]))
    try:
        deadline = time.monotonic() + 90
        before: dict = {}
        while time.monotonic() < deadline and not training(before):
            before = heartbeats(endpoint, 1.5)
        assert training(before), before
        assert all(not tally(hb.counters) for hb in before.values()), before
        started = time.monotonic()
        publish(session, plan)
        published_s = time.monotonic() - started
        deadline = time.monotonic() + 60
        after = heartbeats(endpoint, 1.5)
        while not counted_as_expected(after, exact) and time.monotonic() < deadline:
            after = heartbeats(endpoint, 1.5)
        counted_s = time.monotonic() - started
        assert set(after) == set(before), "every process still reports"
        assert all(hb.pid == before[k].pid and hb.restarts == 0 for k, hb in after.items())
        for p in WORKERS:
            assert tally(after[p].counters) == exact[p], p
            assert not after[p].counters.get("rejected"), p  # nothing misfit reached a role
            gaps = {k: v for k, v in after[p].counters.items() if k.startswith("gaps/")}
            assert all(v < 2**20 for v in gaps.values()), (p, gaps)  # no forged jump counted
        mark = updates(after)
        while updates(after) <= mark and time.monotonic() < deadline + 30:
            after = heartbeats(endpoint, 1.5)
        assert updates(after) > mark > updates(before), "training goes on after the storm"
    finally:
        session.close()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    assert launcher_counts(out) == exact[LAUNCHER], out
    state = load_latest(tmp_path / "runs" / "c" / "checkpoints")
    assert all(torch.isfinite(w).all() for w in state["owner"]["weights"].values())
    sent = Counter(key for key, _ in plan)
    deliveries = sum(n * len(HEARD_BY[key][1]) for key, n in sent.items())
    print(f"{TOTAL:,} malformed messages ({deliveries:,} deliveries) published in "
          f"{published_s:.1f} s, all counted {counted_s:.1f} s after the first")  # fmt: skip
    for key, (_, procs) in HEARD_BY.items():
        name = key.removeprefix(keys.prefix(RUN) + "/")
        print(f"  {name:18} {sent[key]:5} x {len(procs)} subscribers, each counted every one")
