"""The wire codec: round trips, and every malformed input rejected with WireError only."""

from __future__ import annotations

import contextlib

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pabal.messages import (
    SCHEMA_VERSION,
    Batch,
    BatchReply,
    BatchRequest,
    Control,
    EpisodeMessage,
    EvalMessage,
    FlowMessage,
    Gradients,
    Heartbeat,
    TransitionChunk,
    WeightsMessage,
)
from pabal.wire import WIRE_TYPES, WireError, decode, encode

RUN = "run-a"


def chunk(n: int = 3) -> TransitionChunk:
    return TransitionChunk(
        actor=1,
        obs=np.arange(n * 4, dtype=np.float32).reshape(n, 4),
        action=np.ones((n, 2), np.float32),
        reward=np.linspace(0, 1, n).astype(np.float32),
        next_obs=np.zeros((n, 4), np.float32),
        terminated=np.zeros(n, np.uint8),
        truncated=np.ones(n, np.uint8),
    )


EXAMPLES = [
    chunk(),
    FlowMessage(3, 0),
    Gradients(0, 0, 7, 7, 64, np.ones(5), None, None, np.zeros(1, np.float32), {"a": 1.0}),
    Gradients(
        2,
        0,
        8,
        9,
        43,
        np.ones(5, np.float32),
        np.ones(3, np.float32),
        np.ones(1, np.float32),
        np.zeros(2, np.float32),
        {},
    ),
    WeightsMessage(1, 3, {"policy": np.ones(10, np.float32)}),
    EpisodeMessage(0, 100, -3.5, 50, "success"),
    EvalMessage(4, (1.0, 2.0), 1.5, ("success", "timeout")),
    Heartbeat("actor", 0, "host", 123, "running", 1.5, 0, {"env_steps": 10.0}),
    BatchRequest(256),
    BatchReply(None),
    BatchReply(Batch(*(np.zeros((2, 3), np.float32) for _ in range(5)))),
    Control("stop"),
]


def same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(
            same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__
        )
    return a == b


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(message):
    env = decode(encode(message, RUN, "me", 5), type(message), RUN)
    assert env.sender == "me" and env.seq == 5
    assert same(env.body, message)


def raw(message, **patch):
    envelope = msgpack.unpackb(encode(message, RUN, "me", 0), raw=False)
    for key, value in patch.items():
        if key.startswith("body."):
            envelope["body"][key[5:]] = value
        else:
            envelope[key] = value
    return msgpack.packb(envelope, use_bin_type=True)


def arr(a: np.ndarray, **patch) -> dict:
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes(), **patch}


BAD = {
    "schema": raw(chunk(), v=99),
    "other run": raw(chunk(), run="run-b"),
    "wrong type": raw(chunk(), type="WeightsMessage"),
    "seq not int": raw(chunk(), seq="x"),
    "missing field": msgpack.packb(
        {
            "v": SCHEMA_VERSION,
            "run": RUN,
            "from": "x",
            "seq": 0,
            "type": "TransitionChunk",
            "body": {"actor": 1},
        }
    ),
    "extra field": raw(BatchRequest(3), **{"body.evil": 1}),
    "int as bool": raw(BatchRequest(3), **{"body.batch_size": True}),
    "nan": raw(chunk(), **{"body.reward": arr(np.array([np.nan], np.float32))}),
    "inf": raw(chunk(), **{"body.obs": arr(np.full((1, 4), np.inf, np.float32))}),
    "dtype": raw(chunk(), **{"body.reward": arr(np.zeros(2, np.complex64))}),
    "object dtype": raw(chunk(), **{"body.reward": {"dtype": "|O", "shape": [1], "data": b"x"}}),
    "shape mismatch": raw(chunk(), **{"body.reward": arr(np.zeros(3, np.float32), shape=[4])}),
    "negative shape": raw(chunk(), **{"body.reward": arr(np.zeros(0, np.float32), shape=[-1])}),
    "huge": raw(chunk(), **{"body.reward": {"dtype": "<f4", "shape": [1 << 40], "data": b""}}),
    "nan float": raw(EpisodeMessage(0, 1, 1.0, 1), **{"body.episode_return": float("nan")}),
    "not a map": msgpack.packb([1, 2, 3]),
    "truncated": encode(chunk(), RUN, "me", 0)[:-7],
    "garbage": b"\xc1\xff\x00garbage",
    "empty": b"",
}


@pytest.mark.parametrize("data", BAD.values(), ids=BAD.keys())
def test_malformed_is_rejected(data):
    with pytest.raises(WireError):
        decode(
            data, TransitionChunk if b"TransitionChunk" in data or not data else _type_of(data), RUN
        )


def _type_of(data: bytes) -> type:
    for name, cls in WIRE_TYPES.items():
        if name.encode() in data:
            return cls
    return TransitionChunk


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512), st.sampled_from(sorted(WIRE_TYPES)))
def test_random_bytes_never_crash(data, name):
    with contextlib.suppress(WireError):
        decode(data, WIRE_TYPES[name], RUN)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_mutated_messages_never_crash(data):
    message = data.draw(st.sampled_from(EXAMPLES))
    encoded = bytearray(encode(message, RUN, "me", 0))
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(encoded) - 1))
        encoded[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(encoded)))
    try:
        env = decode(bytes(encoded[:cut]), type(message), RUN)
    except WireError:
        return
    for value in vars(env.body).values():  # what decodes is well-formed
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            assert np.isfinite(value).all()


@settings(max_examples=200, deadline=None)
@given(
    st.recursive(
        st.none()
        | st.booleans()
        | st.integers(-(2**63), 2**63 - 1)
        | st.floats()
        | st.text(max_size=8)
        | st.binary(max_size=16),
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
        ),
        max_leaves=20,
    ),
    st.sampled_from(sorted(WIRE_TYPES)),
)
def test_arbitrary_msgpack_bodies_never_crash(body, name):
    data = msgpack.packb(
        {"v": SCHEMA_VERSION, "run": RUN, "from": "x", "seq": 0, "type": name, "body": body}
    )
    with contextlib.suppress(WireError):
        decode(data, WIRE_TYPES[name], RUN)
