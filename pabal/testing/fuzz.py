"""Fuzz soak: a running cluster's own traffic, mutated, and generated well-formed messages on
every key, while the run is watched to train on.

A 2/1/2 Pendulum cluster with tiny networks runs under `pabal-launch` on loopback. A tap records
what the run says on each key; once the owner updates, the fuzzer measures the clean update
rate, then publishes `--messages` payloads spread over every key of the run (batch requests as
queries):

- copies of recorded traffic with one thing wrong: a field deleted, or set to -1, None, a huge
  number, NaN or a value of another type; an array's shape, dtype or bytes changed; the
  envelope's schema version, run, type or sequence number changed;
- well-formed messages whose fields hold arbitrary values of their types.

Both go under the fuzzer's own sender names: a forger that copies a live sender's name and
numbers, or sends a well-formed STOP, is what authentication stops (`pabal.transport.sequences`,
deploy/README.md); generated commands are never STOP or FINISH.

Throughout, every `--window` seconds, the owner's updates must rise at `--min-rate` of the clean
rate or more. At the end no process may have restarted, and every process must have counted as
refused (`rejected/<channel>`) exactly the payloads its decoder, the run's `Scope` and its
sequence numbers refuse, as replayed here.

    .venv/bin/python -m pabal.testing.fuzz [--messages 100000] [--seed 0] [--rate 2000]

Exits 0 when all of that held, 1 otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import subprocess
import sys
import tempfile
import threading
import time
import types
import typing
from collections import Counter, defaultdict, deque
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import yaml
import zenoh

from pabal import builder, metrics
from pabal.config import ROLES, TrainConfig, placement, processes, validate_config
from pabal.messages import (
    FINISH,
    HEARTBEAT_STATES,
    SCHEMA_VERSION,
    STOP,
    Batch,
    BatchRequest,
    Control,
    Heartbeat,
    Scope,
)
from pabal.roles.rounds import round_plan
from pabal.testing.configs import tiny_cluster
from pabal.testing.ports import free_port
from pabal.testing.processes import stop_launcher
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.channels import CHANNELS
from pabal.transport.sequences import SequenceTracker, Verdict
from pabal.transport.zenoh_transport import session_config
from pabal.wire import ALLOWED_DTYPES, WireError, check_meaning, decode, encode

RUN = "fuzz"
Proc = tuple[str, int]  # a process, by its first role
LAUNCHER: Proc = ("launcher", 0)
SENDERS = [f"fuzzer-{n}#0" for n in range(4)]
QUERY_WINDOW = 16  # batch queries in flight
RECORDED = 32  # payloads kept per key
# Values that break a field: what a copy's field is set to.
BREAKS: list[Any] = [-1, None, 2**62, -(2**63), math.nan, "x", [], {}, b"\x00", True]
# Strings generated fields take: every known name but a command that ends the run.
KNOWN = {*ROLES, *HEARTBEAT_STATES, *metrics.OUTCOMES, *metrics.LEARNER_STATS, "policy"}
NAMES = [*sorted(KNOWN - {STOP, FINISH}), "", "x" * 300, "é"]


def cluster_config(root: Path, endpoint: str) -> dict:
    return tiny_cluster(
        RUN,
        endpoint,
        10**9,  # the fuzzer stops it
        run={"dir": str(root / "runs"), "log_interval_updates": 1000},
        buffer={"samples_per_insert": 1, "ratio_tolerance": 3200},
        topology={"actors": 2, "buffers": 1, "learners": 2},
        cluster={"stall_timeout_s": 10},
    )


# ------------------------------------------------------------------ who hears what
def listeners(cfg: TrainConfig) -> dict[str, tuple[Channel, list[Proc]]]:
    """Every key of the run, its channel and the processes that receive it (a process named by
    its first role: its heartbeat carries its transport's counters)."""
    groups = [g for procs in placement(cfg).values() for g in processes(procs)]
    hosted = {proc for g in groups for proc in g[1:]}
    t, name = cfg.topology, cfg.run.name
    plan = round_plan(cfg, t.learners)
    group_of = (lambda i: 0) if plan is None else plan.group_of
    actors = [("actor", i) for i in range(t.actors)]
    heard: dict[str, tuple[Channel, list[Proc]]] = {
        keys.key(name, Channel.GRADIENTS): (Channel.GRADIENTS, [("owner", 0)]),
        keys.key(name, Channel.POLICY): (Channel.POLICY, [*actors, ("evaluator", 0)]),
        keys.key(name, Channel.FLOW): (Channel.FLOW, actors),
        keys.key(name, Channel.EPISODES): (Channel.EPISODES, [LAUNCHER]),
        keys.key(name, Channel.EVAL): (Channel.EVAL, [LAUNCHER]),
        keys.key(name, Channel.CONTROL): (Channel.CONTROL, [g[0] for g in groups] + [LAUNCHER]),
    }
    for i in range(t.buffers):
        heard[keys.key(name, Channel.TRANSITIONS, i)] = (Channel.TRANSITIONS, [("buffer", i)])
        heard[keys.key(name, Channel.BATCH, i)] = (Channel.BATCH, [("buffer", i)])
    for g in range(plan.groups if plan else 1):
        learners = [("learner", i) for i in range(t.learners) if group_of(i) == g]
        heard[keys.key(name, Channel.WEIGHTS, g)] = (
            Channel.WEIGHTS,
            [p for p in learners if p not in hosted],
        )
    for role, index in (proc for g in groups for proc in g):
        heard[keys.heartbeat(name, role, index)] = (Channel.HEARTBEAT, [LAUNCHER])
    return heard


def templates(cfg: TrainConfig) -> dict[Channel, Any]:
    """What to start from on a key the tap has heard nothing on (requests, control)."""
    return {Channel.BATCH: BatchRequest(cfg.algo.batch_size), Channel.CONTROL: Control("fuzz")}


# ------------------------------------------------------------------ payloads
class Fuzzer:
    """Payloads for a key: recorded ones mutated, or generated from a recorded one's type."""

    def __init__(self, rng: np.random.Generator, heard: dict[str, tuple[Channel, list[Proc]]]):
        self.rng = rng
        self.heard = heard
        self._seq: Counter[tuple[str, str]] = Counter()

    def _sender(self, key: str) -> tuple[str, int]:
        """A fuzzer's name and its next number on `key`."""
        sender = self.pick(SENDERS)
        self._seq[(sender, key)] += 1
        return sender, self._seq[(sender, key)] - 1

    def mutated(self, key: str, recorded: bytes) -> bytes:
        """A copy with one thing wrong, under a fuzzer's name."""
        envelope = msgpack.unpackb(recorded, raw=False)
        envelope["from"], envelope["seq"] = self._sender(key)
        if self.coin(0.25):
            self._break_envelope(envelope)
        else:
            self._break_field(envelope["body"])
        return msgpack.packb(envelope, use_bin_type=True)

    def _break_envelope(self, envelope: dict) -> None:
        changes = [
            ("v", SCHEMA_VERSION + 1),
            ("run", "another-run"),
            ("type", "Heartbeat" if envelope["type"] != "Heartbeat" else "Control"),
            ("seq", -1),
            ("seq", 2**40),
            ("from", 7),
        ]
        name, value = changes[int(self.rng.integers(len(changes)))]
        envelope[name] = value

    def _break_field(self, body: dict) -> None:
        name = sorted(body)[int(self.rng.integers(len(body)))]
        value = body[name]
        if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"} and self.coin():
            self._break_array(value)
        elif self.coin(0.2):
            del body[name]
        else:
            body[name] = BREAKS[int(self.rng.integers(len(BREAKS)))]

    def _break_array(self, array: dict) -> None:
        what = self.rng.integers(3)
        if what == 0:
            array["shape"] = [*array["shape"], 2]
        elif what == 1:
            array["dtype"] = "<i8" if array["dtype"] != "<i8" else "<f4"
        else:
            array["data"] = array["data"][: len(array["data"]) // 2]

    def generated(self, key: str, recorded: bytes) -> bytes:
        """A well-formed message of the recorded one's type with arbitrary field values."""
        message = decode(recorded, CHANNELS[self.heard[key][0]].message, RUN).body
        hints = typing.get_type_hints(type(message))
        fields = [f.name for f in dataclasses.fields(message)]
        changed = {n: self.value(hints[n], getattr(message, n)) for n in fields if self.coin()}
        return encode(dataclasses.replace(message, **changed), RUN, *self._sender(key))

    def coin(self, p: float = 0.5) -> bool:
        return bool(self.rng.random() < p)

    def value(self, hint: Any, original: Any) -> Any:
        """An arbitrary value the wire can carry for a field of type `hint`."""
        origin = typing.get_origin(hint)
        if origin in (typing.Union, types.UnionType):
            (inner,) = [o for o in typing.get_args(hint) if o is not type(None)]
            return None if self.coin(0.3) else self.value(inner, original)
        if hint is np.ndarray or isinstance(hint, typing.TypeVar):
            return self.array(original)
        if hint is bool:
            return self.coin()
        if hint is int:
            return self.pick([-1, 0, 1, 2, 7, 2**31, 2**62, -(2**63), self.rng.integers(-99, 99)])
        if hint is float:
            return float(self.pick([0.0, -1.0, 1e300, -1e300, self.rng.normal()]))
        if hint is str:
            return self.pick(NAMES)
        if origin is tuple:
            item = typing.get_args(hint)[0]
            return tuple(self.value(item, None) for _ in range(int(self.rng.integers(4))))
        if origin is dict:
            return self.mapping(original or {}, typing.get_args(hint)[1])
        if hint is Batch or origin is Batch:
            parts = original or (None,) * len(Batch._fields)
            return Batch(*(self.array(a) for a in parts))
        raise TypeError(hint)

    def pick(self, options: list[Any]) -> Any:
        choice = options[int(self.rng.integers(len(options)))]
        return int(choice) if isinstance(choice, np.integer) else choice

    def array(self, original: np.ndarray | None) -> np.ndarray:
        """Of the original's shape with other values at its scale (or a thousand times it), or
        of another dtype and shape."""
        if original is not None and self.coin():
            shape, dtype = original.shape, original.dtype
        else:
            shape = tuple(int(d) for d in self.rng.integers(0, 5, int(self.rng.integers(4))))
            dtype = np.dtype(self.pick(sorted(ALLOWED_DTYPES)))
        scale = float(np.std(original)) if original is not None and original.size else 1.0
        values: np.ndarray = self.rng.normal(0, (scale or 1.0) * self.pick([1.0, 1e3]), shape)
        if dtype.kind == "b":
            values = values > 0
        elif dtype.kind != "f":
            values = np.clip(values, -100, 100)
        return np.asarray(values).astype(dtype)

    def mapping(self, original: dict, value_hint: Any) -> dict:
        out = {k: (v if self.coin() else self.value(value_hint, v)) for k, v in original.items()}
        if out and self.coin(0.3):
            del out[sorted(out)[0]]
        if self.coin(0.3):
            out[self.pick(NAMES)] = self.value(value_hint, None)
        return out


# ------------------------------------------------------------------ the run's side
class Tap:
    """What the run's own processes say (not the fuzzer's), recorded on Zenoh's thread: recent
    payloads by key, the newest heartbeat of every process, the owner's updates over time."""

    def __init__(self, session: zenoh.Session, heard: dict[str, tuple[Channel, list[Proc]]]):
        self.heard = heard
        self.recorded: dict[str, deque[bytes]] = defaultdict(lambda: deque(maxlen=RECORDED))
        self.latest: dict[Proc, Heartbeat] = {}
        self.updates: list[tuple[float, float]] = []  # (monotonic time, owner updates)
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(f"{keys.prefix(RUN)}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if key not in self.heard:
            return
        channel = self.heard[key][0]
        try:
            envelope = decode(payload, CHANNELS[channel].message, RUN)
        except WireError:
            return
        if envelope.sender.startswith("fuzzer-"):
            return
        with self._lock:
            self.recorded[key].append(payload)
            if channel is Channel.HEARTBEAT:
                self._beat(envelope.body)

    def _beat(self, hb: Heartbeat) -> None:
        self.latest[(hb.role, hb.index)] = hb
        if hb.role == "owner" and hb.state == "running":
            self.updates.append((time.monotonic(), hb.counters.get("updates", 0.0)))

    def payloads(self, key: str) -> list[bytes]:
        with self._lock:
            return list(self.recorded.get(key, ()))

    def beats(self) -> dict[Proc, Heartbeat]:
        with self._lock:
            return dict(self.latest)

    def rate(self, since: float) -> float | None:
        """The owner's updates per second since `since`."""
        with self._lock:
            points = [p for p in self.updates if p[0] >= since]
        if len(points) < 2 or points[-1][0] <= points[0][0]:
            return None
        return (points[-1][1] - points[0][1]) / (points[-1][0] - points[0][0])

    def close(self) -> None:
        self._sub.undeclare()


# ------------------------------------------------------------------ accounting
def refusals(
    plan: list[tuple[str, bytes]], heard: dict[str, tuple[Channel, list[Proc]]], scope: Scope
) -> dict[Proc, Counter[str]]:
    """What each process must count as refused, replaying its checks: the decoder, the run's
    scope, and (on published keys) its sequence numbers."""
    counted: dict[Proc, Counter[str]] = defaultdict(Counter)
    sequences: dict[Proc, SequenceTracker] = defaultdict(SequenceTracker)
    for key, payload in plan:
        channel, procs = heard[key]
        for proc in procs:
            if refused(key, payload, channel, sequences[proc], scope):
                counted[proc][f"rejected/{channel.value}"] += 1
    return {p: c for p, c in counted.items() if c}


def refused(key: str, payload: bytes, channel: Channel, seq: SequenceTracker, scope: Scope) -> bool:
    try:
        envelope = decode(payload, CHANNELS[channel].message, RUN)
        check_meaning(channel, envelope.body, scope)
    except WireError:
        return True
    if channel is Channel.BATCH:  # a query: answered, not sequenced
        return False
    verdict, _ = seq.check(envelope.sender, key, envelope.seq, now=0.0)
    return verdict not in (Verdict.NEXT, Verdict.GAP)


def rejected(counters: dict[str, float]) -> Counter[str]:
    return Counter({k: int(v) for k, v in counters.items() if k.startswith("rejected/") and v})


def launcher_rejected(out: str) -> Counter[str]:
    """What the launcher refused, from the line its transport prints on closing."""
    match = re.search(r"^launcher-\S+: .*?(\{.*\})$", out, re.MULTILINE)
    return rejected(json.loads(match.group(1)) if match else {})


def covers(counted: Counter[str] | None, expected: Counter[str]) -> bool:
    return all((counted or Counter())[k] >= n for k, n in expected.items())


# ------------------------------------------------------------------ the soak
@dataclasses.dataclass
class Result:
    published: int = 0
    deliveries: int = 0
    clean_rate: float = 0.0
    ratios: list[float] = dataclasses.field(default_factory=list)  # per window, of clean
    restarted: list[str] = dataclasses.field(default_factory=list)
    expected: dict[Proc, Counter[str]] = dataclasses.field(default_factory=dict)
    counted: dict[Proc, Counter[str]] = dataclasses.field(default_factory=dict)
    problems: list[str] = dataclasses.field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def spoiled(self) -> dict[Proc, Counter[str]]:
        """Refused beyond the fuzzer's payloads: genuine messages a forged one taken spoiled
        (weights it loaded, say, make a learner's gradients refused)."""
        extra = {p: c - self.expected.get(p, Counter()) for p, c in self.counted.items()}
        return {p: c for p, c in extra.items() if c}


def soak(root: Path, messages: int, seed: int, rate: float, window: float, min_rate: float):
    """Start the cluster, fuzz it, stop it; what happened."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = root / "cluster.yaml"
    path.write_text(yaml.safe_dump(cluster_config(root, endpoint), sort_keys=False))
    cfg = validate_config(yaml.safe_load(path.read_text()))
    heard, scope = listeners(cfg), builder.scope(cfg)
    result = Result()
    with (root / "launch.out").open("w") as out:
        launcher = subprocess.Popen(
            [sys.executable, "-m", "pabal.cli.launch", str(path)],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    session = zenoh.open(session_config("client", connect=[endpoint]))
    tap = Tap(session, heard)
    try:
        before = wait_training(tap, launcher, window)
        result.clean_rate = tap.rate(time.monotonic() - window) or 0.0
        plan = fuzz(session, tap, Fuzzer(np.random.default_rng(seed), heard), cfg, rate, window,
                    messages, result)  # fmt: skip
        result.expected = refusals(plan, heard, scope)
        result.counted = settle(tap, result.expected, before)
        after = tap.beats()
        result.restarted = [
            f"{r}:{i}" for (r, i), hb in after.items() if hb.pid != before[(r, i)].pid
        ]
    finally:
        tap.close()
        session.close()
        stop_launcher(launcher)
    counted = launcher_rejected((root / "launch.out").read_text())
    if counted or LAUNCHER in result.expected:
        result.counted[LAUNCHER] = counted
    judge(result, min_rate)
    return result


def wait_training(tap: Tap, launcher: subprocess.Popen, window: float) -> dict[Proc, Heartbeat]:
    """Until every process runs and the owner has updated, then a window more (the clean
    rate's); their heartbeats."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and launcher.poll() is None:
        beats = tap.beats()
        owner = beats.get(("owner", 0))
        running = bool(beats) and all(hb.state == "running" for hb in beats.values())
        if running and owner is not None and owner.counters.get("updates", 0) > 50:
            break
        time.sleep(0.2)
    else:
        raise RuntimeError("the cluster did not start training")
    time.sleep(window)
    return tap.beats()


def fuzz(session, tap, fuzzer, cfg, rate, window, messages, result) -> list[tuple[str, bytes]]:
    """Publish `messages` payloads at `rate` per second on every key, checking the update rate
    every window; the (key, payload) plan as published."""
    heard, start, rng = fuzzer.heard, templates(cfg), fuzzer.rng
    publishers = {
        key: session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        for key, (channel, _) in heard.items()
        if channel is not Channel.BATCH
    }
    plan: list[tuple[str, bytes]] = []
    queries: deque[Any] = deque()
    order = sorted(heard)
    began = window_start = time.monotonic()
    while len(plan) < messages:
        key = order[int(rng.integers(len(order)))]
        channel = heard[key][0]
        recorded = tap.payloads(key) or (
            [encode(start[channel], RUN, "template", 0)] if channel in start else []
        )
        if not recorded:
            continue  # nothing said on this key yet
        source = recorded[int(rng.integers(len(recorded)))]
        payload = (fuzzer.mutated if fuzzer.coin() else fuzzer.generated)(key, source)
        if channel is Channel.BATCH:
            queries.append(session.get(key, payload=payload, timeout=30.0))
            while len(queries) > QUERY_WINDOW:
                for _ in queries.popleft():  # until the buffer's reply ends the query
                    pass
        else:
            publishers[key].put(payload)
        plan.append((key, payload))
        result.deliveries += len(heard[key][1])
        window_start = check_window(tap, window_start, window, result)
        time.sleep(max(0.0, began + len(plan) / rate - time.monotonic()))
    for handler in queries:
        for _ in handler:
            pass
    time.sleep(window)  # and the window after the last
    check_window(tap, window_start, window, result, force=True)
    for pub in publishers.values():
        pub.undeclare()
    result.published = len(plan)
    return plan


def check_window(tap: Tap, start: float, window: float, result: Result, force=False) -> float:
    """The owner's rate over a window that has passed, as a share of the clean rate; when the
    next window starts."""
    now = time.monotonic()
    if now - start < window and not force:
        return start
    measured = tap.rate(start)
    result.ratios.append(0.0 if measured is None else measured / (result.clean_rate or math.inf))
    return now


def settle(tap: Tap, expected: dict[Proc, Counter[str]], before: dict) -> dict:
    """The workers' refusals since `before`, once each has counted what it must (30 s at
    most); genuine messages spoiled by forged ones taken may add to them."""
    base = {p: rejected(hb.counters) for p, hb in before.items()}
    deadline = time.monotonic() + 30
    while True:
        since = {p: rejected(hb.counters) - base.get(p, Counter()) for p, hb in tap.beats().items()}
        counted = {p: c for p, c in since.items() if c}
        done = all(covers(counted.get(p), c) for p, c in expected.items() if p != LAUNCHER)
        if done or time.monotonic() > deadline:
            return counted
        time.sleep(0.5)


def judge(result: Result, min_rate: float) -> None:
    if result.restarted:
        result.problems.append(f"restarted: {', '.join(result.restarted)}")
    low = [r for r in result.ratios if r < min_rate]
    if low or not result.ratios:
        result.problems.append(f"update rate below {min_rate:.0%} of clean in {len(low)} windows")
    for proc, expected in sorted(result.expected.items()):
        if not covers(result.counted.get(proc), expected):
            result.problems.append(
                f"{proc[0]}:{proc[1]} counted {dict(result.counted.get(proc, {}))}, "
                f"expected at least {dict(expected)}"
            )


def report(result: Result) -> str:
    lines = [
        f"published {result.published:,} payloads ({result.deliveries:,} deliveries)",
        f"clean update rate {result.clean_rate:.1f}/s; per window, of clean: "
        + ", ".join(f"{r:.0%}" for r in result.ratios),
        f"restarted: {', '.join(result.restarted) or 'none'}",
    ]
    for proc, counts in sorted(result.expected.items()):
        lines.append(f"  {proc[0]}:{proc[1]:<3} refused {sum(counts.values()):6,}  {dict(counts)}")
    for proc, counts in sorted(result.spoiled.items()):
        lines.append(f"  {proc[0]}:{proc[1]:<3} also refused genuine ones: {dict(counts)}")
    lines += [f"problem: {p}" for p in result.problems]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--messages", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rate", type=float, default=2000.0, help="payloads per second")
    parser.add_argument("--window", type=float, default=5.0, help="s per update-rate check")
    parser.add_argument("--min-rate", type=float, default=0.5, help="share of the clean rate")
    parser.add_argument("--out", type=Path, default=None, help="keep the run here")
    args = parser.parse_args(argv)
    run = (args.messages, args.seed, args.rate, args.window, args.min_rate)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        result = soak(args.out.resolve(), *run)
    else:
        with tempfile.TemporaryDirectory(prefix="pabal-fuzz-") as tmp:
            result = soak(Path(tmp), *run)
    print(report(result))
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
