"""The wire format: msgpack envelopes around typed messages. Never pickle.

    {"v": SCHEMA_VERSION, "run": run_id, "from": "name#life", "seq": n, "type": "Gradients",
     "body": {field: value, ...}}

"from" names the sending process and its incarnation, "seq" numbers its messages per key from
0 (`pabal.transport.sequences`).

Arrays travel as {"dtype": "<f4", "shape": [..], "data": raw bytes}. `decode` checks the
envelope, the type, every field's type, array dtypes, shapes and sizes, and that float arrays
are finite; anything else raises `WireError`, which receivers drop and count by channel and
reason (`count_rejected`). Receivers then check what the values mean (`check_meaning`), and
refuse and count what no process of the run could have sent in the same way.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections import Counter
from typing import Any, Literal

import msgpack
import numpy as np

from pabal.messages import SCHEMA_VERSION, Batch, Scope
from pabal.transport.channels import CHANNELS, Channel

# Larger arrays are refused outright (a full weight broadcast of the paper's nets is ~5 MB).
MAX_ARRAY_BYTES = 64 << 20
ALLOWED_DTYPES = {"<f4", "<f8", "|u1", "<i4", "<i8", "|b1"}


# Which check refused a message; receivers count each under `wire_error/<reason>`. "meaning":
# it decodes, but to values no process of the run could send (`messages.Scope`).
Reason = Literal[
    "unpack",
    "envelope",
    "version",
    "run",
    "type",
    "schema",
    "array",
    "nonfinite",
    "sequence",
    "meaning",
]


class WireError(ValueError):
    """A message that does not decode to what its key promises."""

    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclasses.dataclass(frozen=True)
class Envelope:
    """Who sent a message, in which run, as their n-th message on that key."""

    run: str
    sender: str
    seq: int
    body: Any


# Every type that may travel, by name: what the channels carry and answer.
WIRE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for spec in CHANNELS.values()
    for cls in (spec.message, spec.reply)
    if cls is not None
}


def encode(message: Any, run: str, sender: str, seq: int) -> bytes:
    body = {f.name: _pack(getattr(message, f.name)) for f in dataclasses.fields(message)}
    envelope = {
        "v": SCHEMA_VERSION,
        "run": run,
        "from": sender,
        "seq": seq,
        "type": type(message).__name__,
        "body": body,
    }
    return msgpack.packb(envelope, use_bin_type=True)


def decode(data: bytes, expected: type, run: str) -> Envelope:
    """Decode and validate; raise WireError on anything unexpected."""
    try:
        raw = msgpack.unpackb(data, raw=False, strict_map_key=True, max_bin_len=MAX_ARRAY_BYTES)
    except Exception as exc:  # msgpack raises many types on garbage
        raise WireError("unpack", type(exc).__name__) from None
    if not isinstance(raw, dict):
        raise WireError("envelope", "not a map")
    if raw.get("v") != SCHEMA_VERSION:
        raise WireError("version", f"{raw.get('v')!r}, expected {SCHEMA_VERSION}")
    if raw.get("run") != run:
        raise WireError("run", "message from another run")
    sender, seq = raw.get("from"), raw.get("seq")
    if not isinstance(sender, str) or not isinstance(seq, int) or isinstance(seq, bool):
        raise WireError("envelope", "bad sender or sequence number")
    if raw.get("type") != expected.__name__:
        raise WireError("type", f"{raw.get('type')!r}, expected {expected.__name__}")
    body = raw.get("body")
    if not isinstance(body, dict):
        raise WireError("envelope", "body is not a map")
    return Envelope(run=run, sender=sender, seq=seq, body=_build(expected, body))


def check_meaning(channel: Channel, message: Any, scope: Scope | None) -> None:
    """Raise WireError("meaning") if no process of the run could have sent `message` (or the
    reply) on `channel`; with no scope (a monitor without the run's config) nothing is known."""
    why = None if scope is None else CHANNELS[channel].fault(message, scope)
    if why is not None:
        raise WireError("meaning", f"{channel.value}: {why}")


def count_rejected(counts: Counter[str], channel: Channel, error: WireError) -> None:
    """A refused message, in a receiver's counters: by channel and by reason."""
    counts[f"rejected/{channel.value}"] += 1
    counts[f"wire_error/{error.reason}"] += 1


def _pack(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value)
        data = arr.data.cast("B") if arr.size else b""  # packed without a copy
        return {"dtype": arr.dtype.str, "shape": list(arr.shape), "data": data}
    if isinstance(value, dict):
        return {k: _pack(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_pack(v) for v in value]
    if isinstance(value, Batch):
        return [_pack(v) for v in value]
    return value


@functools.cache
def _schema(cls: type) -> tuple[dict[str, Any], frozenset[str]]:
    return typing.get_type_hints(cls), frozenset(f.name for f in dataclasses.fields(cls))


def _build(cls: type, body: dict[str, Any]) -> Any:
    hints, names = _schema(cls)
    if set(body) != names:
        raise WireError("schema", f"{cls.__name__}: fields {sorted(body)} != {sorted(names)}")
    return cls(**{name: _check(hints[name], body[name], f"{cls.__name__}.{name}") for name in body})


def _check(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        (inner,) = [o for o in options if o is not type(None)]
        return _check(inner, value, where)
    if hint is np.ndarray or isinstance(hint, typing.TypeVar):  # Gradients[A]: arrays on the wire
        return _array(value, where)
    if hint is bool:
        return _expect(value, bool, where)
    if hint is int:
        if isinstance(value, bool):
            raise WireError("schema", f"{where}: expected int")
        return _expect(value, int, where)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise WireError("schema", f"{where}: expected float")
        if not math.isfinite(value):
            raise WireError("nonfinite", where)
        return float(value)
    if hint is str:
        return _expect(value, str, where)
    if origin is dict:
        key_t, val_t = typing.get_args(hint)
        _expect(value, dict, where)
        return {
            _check(key_t, k, where): _check(val_t, v, f"{where}[{k}]") for k, v in value.items()
        }
    if origin is tuple:
        (item_t, _) = typing.get_args(hint)
        _expect(value, list, where)
        return tuple(_check(item_t, v, where) for v in value)
    if hint is Batch or origin is Batch:
        _expect(value, list, where)
        if len(value) != len(Batch._fields):
            raise WireError("schema", f"{where}: batch of {len(value)} arrays")
        return Batch(
            *(_array(v, f"{where}.{n}") for v, n in zip(value, Batch._fields, strict=True))
        )
    raise WireError("schema", f"{where}: unsupported type {hint}")


def _expect(value: Any, kind: type, where: str) -> Any:
    if not isinstance(value, kind):
        raise WireError("schema", f"{where}: expected {kind.__name__}, got {type(value).__name__}")
    return value


def _array(value: Any, where: str) -> np.ndarray:
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise WireError("array", f"{where}: not an array")
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if dtype not in ALLOWED_DTYPES:
        raise WireError("array", f"{where}: dtype {dtype!r} not allowed")
    if (
        not isinstance(shape, list)
        or len(shape) > 4
        or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
    ):
        raise WireError("array", f"{where}: bad shape")
    if not isinstance(data, bytes):
        raise WireError("array", f"{where}: data is not bytes")
    itemsize = np.dtype(dtype).itemsize
    if math.prod(shape) * itemsize != len(data) or len(data) > MAX_ARRAY_BYTES:
        raise WireError("array", f"{where}: {len(data)} bytes do not fit shape {shape} of {dtype}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape)
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise WireError("nonfinite", f"{where}: NaN or inf")
    return arr
