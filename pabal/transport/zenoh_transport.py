"""Zenoh transport: the `Transport` interface over Zenoh pub/sub and queries.

Open one per process, inside that process (Zenoh is not fork-safe). Zenoh's callbacks run on
Zenoh's threads, so they only copy the payload into a bounded deque; decoding, validation and
the roles' work happen in the role's own thread, in `drain` and `pump`.

Every payload that reaches a subscription is accounted for: delivered, `rejected/<channel>`
(with `wire_error/<reason>`) when it does not decode, means what no process of the run could
send (`scope`, `pabal.messages.Scope`) or its sequence number is one no sender could have sent
(`pabal.transport.sequences`), `superseded/<channel>` when newer weights replace it, or
`dropped/<channel>` when the queue's byte bound pushes it out undecoded. Messages lost before
they arrive show as `gaps/<channel>`.
"""

from __future__ import annotations

import json
import queue
import secrets
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from pabal.config import TlsConfig
from pabal.messages import Scope
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.channels import CHANNELS, DROPPABLE, KEEP_LAST
from pabal.transport.sequences import SequenceTracker, Verdict
from pabal.wire import WireError, check_meaning, count_rejected, decode, encode

REQUEST_TIMEOUT_S = 2.0
# Inbound queues are bounded in bytes, not messages: room for a message of the wire's largest
# size and many small ones (a gradient of the paper's nets is ~2 MB, a broadcast ~5 MB).
QUEUE_BYTES = 128 << 20
PAYLOAD_OVERHEAD = 64  # bytes charged per queued payload, so that empty ones are bounded too
PENDING_QUERIES = 64
# Encoded bytes this process's session sent and received (messages, requests and replies).
BYTES_OUT, BYTES_IN = "bytes_out", "bytes_in"
# What `close` reports: inbound messages that did not decode, those pushed out undecoded, and
# those that never arrived.
INBOUND_LOSSES = ("rejected/", "wire_error/", "dropped/", "gaps/")


def tls_settings(tls: TlsConfig, identity: str, listen: bool = False) -> dict[str, Any]:
    """Zenoh's mutual-TLS settings for a process of `identity` (the router also listens)."""
    cert, key = (str(f) for f in tls.files(identity))
    settings = {
        "root_ca_certificate": str(tls.ca),
        "connect_certificate": cert,
        "connect_private_key": key,
        "enable_mtls": True,
    }
    if listen:
        settings |= {"listen_certificate": cert, "listen_private_key": key}
    return settings


def session_config(
    mode: str,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    connect_timeout_ms: int = 30_000,
    tls: dict[str, Any] | None = None,
    access_control: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A Zenoh config with multicast scouting off: peers meet only through named endpoints."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        conf.insert_json5("connect/timeout_ms", str(connect_timeout_ms))
        conf.insert_json5("connect/exit_on_failure", "false")
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if access_control:
        conf.insert_json5("access_control", json.dumps(access_control))
    return conf


class ZenohSubscription:
    """Received payloads, bounded in bytes; decoded and validated only when drained."""

    def __init__(
        self,
        channel: Channel,
        run: str,
        max_bytes: int,
        counts: Counter[str],
        activity: threading.Event,
        scope: Callable[[], Scope | None] = lambda: None,
    ) -> None:
        self.channel = channel
        self.activity = activity
        self._scope = scope  # the transport's, read when draining
        self.expected = CHANNELS[channel].message
        self.run = run
        self.max_bytes = max_bytes
        self.payloads: deque[tuple[str, bytes]] = deque()  # (key, payload)
        self._bytes = 0
        self._lock = threading.Lock()  # Zenoh's thread appends while the role's thread drains
        self._counts = counts
        self._sequences = SequenceTracker()
        self._keep = KEEP_LAST.get(channel)
        self._pushed_out = f"{'superseded' if self._keep else 'dropped'}/{channel.value}"

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh's thread: copy and enqueue, pushing out the oldest past the byte bound."""
        data = sample.payload.to_bytes()
        with self._lock:
            self._counts[BYTES_IN] += len(data)
            self.payloads.append((str(sample.key_expr), data))
            self._bytes += len(data) + PAYLOAD_OVERHEAD
            while self._bytes > self.max_bytes and len(self.payloads) > 1:
                self._bytes -= len(self.payloads.popleft()[1]) + PAYLOAD_OVERHEAD
                self._counts[self._pushed_out] += 1
        self.activity.set()

    def _pop(self) -> tuple[str, bytes] | None:
        with self._lock:
            if not self.payloads:
                return None
            key, data = self.payloads.popleft()
            self._bytes -= len(data) + PAYLOAD_OVERHEAD
            return key, data

    def drain(self, limit: int | None = None) -> list[Any]:
        """Decode what has arrived. Keep-last channels return only their newest messages, but
        decode every payload first, so that each malformed one is counted."""
        out: list[Any] = []
        while limit is None or len(out) < limit:
            popped = self._pop()
            if popped is None:
                break
            key, data = popped
            try:
                envelope = decode(data, self.expected, self.run)
                check_meaning(self.channel, envelope.body, self._scope())
                self._track(key, envelope.sender, envelope.seq)
            except WireError as exc:
                count_rejected(self._counts, self.channel, exc)
                continue
            out.append(envelope.body)
        if self._keep is not None and len(out) > self._keep:
            self._counts[f"superseded/{self.channel.value}"] += len(out) - self._keep
            out = out[-self._keep :]
        return out

    def _track(self, key: str, sender: str, seq: int) -> None:
        """Count a gap in the sender's sequence; refuse a number it could not have sent."""
        verdict, missing = self._sequences.check(sender, key, seq, time.monotonic())
        if verdict is Verdict.GAP:
            self._counts[f"gaps/{self.channel.value}"] += missing
        elif verdict is not Verdict.NEXT:
            raise WireError("sequence", f"{verdict.value} sequence number {seq} from {sender}")


class ZenohTransport:
    """One Zenoh session; a publisher per key, declared on first use."""

    def __init__(
        self,
        config: zenoh.Config,
        run: str,
        sender: str,
        queue_bytes: int = QUEUE_BYTES,
        request_timeout_s: float = REQUEST_TIMEOUT_S,
        remote_only: bool = False,
        scope: Scope | None = None,
    ) -> None:
        self.session = zenoh.open(config)
        # What the run can send; messages outside it are refused when drained. Set once the
        # process knows it (`pabal.runtime.drivers.host`); None checks only the wire format.
        self.scope = scope
        # Set where the process's own roles talk by reference (`HostedTransport`): this session
        # then neither hears its own messages nor counts its own subscribers as wanting them.
        self._locality = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        self.run = run
        self.sender = sender
        # On the wire: the name and this session's incarnation, whose sequences start at 0.
        self.origin = f"{sender}#{secrets.token_hex(4)}"
        self.queue_bytes = queue_bytes
        self.request_timeout_s = request_timeout_s
        self._counts: Counter[str] = Counter()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._seq: Counter[str] = Counter()
        self._matched: set[str] = set()  # keys whose publisher has reached a subscriber
        self._declared: list[Any] = []
        self._subscriptions: list[ZenohSubscription] = []
        self._handlers: dict[str, tuple[Channel, Callable[[Any], Any]]] = {}
        self._queries: queue.Queue[tuple[str, zenoh.Query]] = queue.Queue(PENDING_QUERIES)
        # Set by Zenoh's threads whenever something arrives, so an idle loop can wake at once.
        self.activity = threading.Event()

    # ------------------------------------------------------------ pub/sub
    def subscribe(self, channel: Channel, index: int | None = None) -> ZenohSubscription:
        return self.subscribe_key(keys.key(self.run, channel, index), channel)

    def subscribe_key(self, key_expr: str, channel: Channel) -> ZenohSubscription:
        """Subscribe to any key expression (e.g. every heartbeat) carrying `channel`'s type."""
        sub = ZenohSubscription(
            channel, self.run, self.queue_bytes, self._counts, self.activity, lambda: self.scope
        )
        declared = self.session.declare_subscriber(
            key_expr, sub.on_sample, allowed_origin=self._locality
        )
        self._declared.append(declared)
        self._subscriptions.append(sub)
        return sub

    def publish(self, channel: Channel, message: Any, index: int | None = None) -> None:
        self.publish_key(keys.key(self.run, channel, index), channel, message)

    def publish_key(self, key_expr: str, channel: Channel, message: Any) -> None:
        seq = self._seq[key_expr]
        self._seq[key_expr] += 1
        try:
            publisher = self._publisher(key_expr, channel)
            if channel not in DROPPABLE:
                self._count_unrouted(key_expr, channel, publisher)
            data = encode(message, self.run, self.origin, seq)
            publisher.put(data)
            self._counts[BYTES_OUT] += len(data)
        except zenoh.ZError:
            self._counts[f"send_failed/{channel.value}"] += 1

    def _count_unrouted(self, key_expr: str, channel: Channel, publisher: zenoh.Publisher) -> None:
        """Count a message that must not be lost but goes nowhere: its key had subscribers,
        and none is reachable now (the link to the router is down, or they all went away).
        A new publisher reports no match until the router answers, so it is not counted."""
        # zenoh's stubs type matching_status as bool; it is a MatchingStatus.
        if publisher.matching_status.matching:  # type: ignore[attr-defined]
            self._matched.add(key_expr)
        elif key_expr in self._matched:
            self._counts[f"unrouted/{channel.value}"] += 1

    def wanted(self, channel: Channel, index: int | None = None) -> bool:
        publisher = self._publisher(keys.key(self.run, channel, index), channel)
        return bool(publisher.matching_status.matching)  # type: ignore[attr-defined]  # as above

    def _publisher(self, key_expr: str, channel: Channel) -> zenoh.Publisher:
        pub = self._publishers.get(key_expr)
        if pub is None:
            congestion = (
                zenoh.CongestionControl.DROP
                if channel in DROPPABLE
                else zenoh.CongestionControl.BLOCK
            )
            pub = self.session.declare_publisher(
                key_expr,
                congestion_control=congestion,
                reliability=zenoh.Reliability.RELIABLE,
                allowed_destination=self._locality,
            )
            self._publishers[key_expr] = pub
        return pub

    # ------------------------------------------------------------ queries
    def serve(self, channel: Channel, index: int, handler: Callable[[Any], Any]) -> None:
        key_expr = keys.key(self.run, channel, index)
        self._handlers[key_expr] = (channel, handler)

        def on_query(query: zenoh.Query) -> None:  # Zenoh's thread: enqueue only
            try:
                self._queries.put_nowait((key_expr, query))
            except queue.Full:
                self._counts[f"dropped/{channel.value}"] += 1
            self.activity.set()

        self._declared.append(self.session.declare_queryable(key_expr, on_query))

    def pump(self) -> None:
        """Answer every pending query with its handler, in this (the role's) thread."""
        while True:
            try:
                key_expr, query = self._queries.get_nowait()
            except queue.Empty:
                return
            channel, handler = self._handlers[key_expr]
            self._answer(key_expr, channel, handler, query)

    def _answer(self, key_expr: str, channel: Channel, handler: Callable, query: Any) -> None:
        try:
            data = query.payload.to_bytes() if query.payload is not None else b""
            request = decode(data, CHANNELS[channel].message, self.run).body
            check_meaning(channel, request, self.scope)
        except WireError as exc:
            count_rejected(self._counts, channel, exc)
            query.reply_err(b"bad request")
            return
        reply = handler(request)
        seq = self._seq[key_expr]
        self._seq[key_expr] += 1
        encoded = encode(reply, self.run, self.origin, seq)
        query.reply(key_expr, encoded)
        self._counts[BYTES_IN] += len(data)
        self._counts[BYTES_OUT] += len(encoded)

    def request(self, channel: Channel, index: int, payload: Any) -> Callable[[], Any | None]:
        key_expr = keys.key(self.run, channel, index)
        seq = self._seq[key_expr]
        self._seq[key_expr] += 1
        data = encode(payload, self.run, self.origin, seq)
        self._counts[BYTES_OUT] += len(data)
        try:
            replies = self.session.get(key_expr, payload=data, timeout=self.request_timeout_s)
        except zenoh.ZError:
            self._counts[f"send_failed/{channel.value}"] += 1
            return lambda: None
        return lambda: self._first_reply(channel, replies)

    def _first_reply(self, channel: Channel, replies: Any) -> Any | None:
        try:
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    expected = CHANNELS[channel].reply
                    if expected is None:
                        raise ValueError(f"{channel.value} is not a request channel")
                    data = reply.ok.payload.to_bytes()
                    self._counts[BYTES_IN] += len(data)
                    body = decode(data, expected, self.run).body
                    check_meaning(channel, body, self.scope)
                    return body
                except WireError as exc:
                    count_rejected(self._counts, channel, exc)
        except zenoh.ZError:
            self._counts[f"send_failed/{channel.value}"] += 1
        return None

    def counters(self) -> dict[str, int]:
        """Drops, rejections and gaps so far, and the current depth of every inbound queue."""
        depths: Counter[str] = Counter()
        for sub in self._subscriptions:
            depths[f"queue/{sub.channel.value}"] += len(sub.payloads)
        depths["queue/requests"] = self._queries.qsize()
        return {**self._counts, **depths}

    def wait(self, timeout_s: float) -> None:
        """Sleep until a message or query arrives, or `timeout_s` passes."""
        self.activity.wait(timeout_s)
        self.activity.clear()

    def close(self) -> None:
        """Close the session, first printing what was rejected or dropped on the way in: a
        launcher sends no heartbeat, so this line is its only record of stray traffic."""
        losses = {k: v for k, v in sorted(self._counts.items()) if k.startswith(INBOUND_LOSSES)}
        if losses:
            line = f"{self.sender}: inbound messages rejected, dropped or lost {json.dumps(losses)}"
            print(line, file=sys.stderr, flush=True)
        for declared in self._declared:
            declared.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self.session.close()
