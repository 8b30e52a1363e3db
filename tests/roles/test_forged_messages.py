"""Forged messages fed to every role that receives them, one property test per message type.

Each example takes the messages a receiver really gets and changes any of their fields to any
value of the field's type (an envelope that decodes: hypothesis, derandomized in CI). Fed to
the receiver, none raises. Those that mean what no process of the run could send are counted
as refused, and a receiver fed them among its real messages ends in the state it reaches on
the real ones alone: no forged value is taken. Those that could be genuine (a real buffer's
index with another credit) are taken like genuine ones and break nothing.

Receivers run over the in-process transport with the run's scope, as single mode's roles do;
the Zenoh transport applies the same checks (`tests/test_meaning.py`, `test_bad_input.py`).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import tiny_config
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pabal import builder, metrics
from pabal.algo.dsac import DSACModel, DSACOptimizer
from pabal.config import ROLES, TrainConfig
from pabal.messages import (
    FINISH,
    HEARTBEAT_STATES,
    STOP,
    Batch,
    BatchReply,
    BatchRequest,
    Control,
    EpisodeMessage,
    EvalMessage,
    FlowMessage,
    Gradients,
    GroupMessage,
    Heartbeat,
    ReadyMessage,
    Scope,
    TransitionChunk,
    WeightsMessage,
)
from pabal.monitor.state import Tracker
from pabal.roles.learner import PACE_TIMEOUT_S
from pabal.roles.reducing import GroupCoordinator
from pabal.rundir import RunDir
from pabal.runtime.drivers import ActorDriver, BufferDriver, EvaluatorDriver, LearnerDriver
from pabal.runtime.liveness import Liveness
from pabal.runtime.recorder import Recorder
from pabal.transport.base import Channel
from pabal.transport.channels import CHANNELS
from pabal.transport.collective import SoloCollective
from pabal.transport.inproc import InProcTransport
from pabal.wire import ALLOWED_DTYPES, decode, encode

RUN = "c"
RUN_DIRS = itertools.count()
EXAMPLES = settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def cfg(runs) -> TrainConfig:
    """The issue's 2/1/2 topology on tiny Pendulum; async, so a gradient is one update."""
    return tiny_config(
        runs,
        topology={"actors": 2, "buffers": 1, "learners": 2},
        owner={"combine": "async"},
        buffer={"samples_per_insert": None},
    )


@pytest.fixture(scope="module")
def scope(cfg) -> Scope:
    return builder.scope(cfg)


@pytest.fixture(scope="module")
def model(cfg) -> DSACModel:
    env = builder.make_env(cfg.env)
    m = builder.build_model(cfg, env, torch.device("cpu"))
    env.close()
    m.incarnation = 1
    return m


# ------------------------------------------------------------------ arbitrary field values
INTS = st.one_of(
    st.integers(-3, 40),
    st.sampled_from([-(2**63), -1, 2**31 - 1, 2**31, 10**9, 2**62, 2**63 - 1]),
    st.integers(-(2**63), 2**63 - 1),
)
FLOATS = st.floats(allow_nan=False, allow_infinity=False)
STRINGS = st.one_of(
    st.sampled_from(
        [*ROLES, *HEARTBEAT_STATES, *metrics.OUTCOMES, *DSACModel.GROUPS, "finish", "noop"]
    ),
    st.text(max_size=12),
)


def arrays(original: np.ndarray | None) -> st.SearchStrategy[np.ndarray]:
    """An array of the original's shape and dtype with any values, or of any allowed dtype and
    a small shape."""

    def of(dtype: np.dtype, shape: tuple[int, ...]) -> st.SearchStrategy[np.ndarray]:
        finite = {"allow_nan": False, "allow_infinity": False} if dtype.kind == "f" else {}
        return hnp.arrays(dtype, shape, elements=hnp.from_dtype(dtype, **finite))

    dtypes = st.sampled_from(sorted(ALLOWED_DTYPES)).map(np.dtype)
    shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)
    anything = st.tuples(dtypes, shapes).flatmap(lambda ds: of(*ds))
    return anything if original is None else st.one_of(of(original.dtype, original.shape), anything)


def values(hint: Any, original: Any) -> st.SearchStrategy[Any]:
    """Any value of type `hint` the wire can carry, near `original` where it helps."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        (inner,) = [o for o in typing.get_args(hint) if o is not type(None)]
        return st.one_of(st.none(), values(inner, original))
    if hint is np.ndarray or isinstance(hint, typing.TypeVar):
        return arrays(original)
    if hint is bool:
        return st.booleans()
    if hint is int:
        return INTS
    if hint is float:
        return FLOATS
    if hint is str:
        return STRINGS
    if origin is tuple:
        item = typing.get_args(hint)[0]
        return st.lists(values(item, None), max_size=4).map(tuple)
    if origin is dict:
        return mappings(original or {}, typing.get_args(hint)[1])
    if hint is Batch or origin is Batch:
        fields = original or (None,) * len(Batch._fields)
        return st.tuples(*(arrays(a) for a in fields)).map(lambda a: Batch(*a))
    raise TypeError(hint)


@st.composite
def mappings(draw: st.DrawFn, original: dict, value_hint: Any) -> dict:
    """The original's entries, some dropped or changed, and some added."""
    kept = draw(st.sets(st.sampled_from(sorted(original)))) if original else set()
    out = {k: draw(st.one_of(st.just(original[k]), values(value_hint, original[k]))) for k in kept}
    extra = draw(st.dictionaries(STRINGS, values(value_hint, None), max_size=2))
    return {**extra, **out}


@st.composite
def forgeries(draw: st.DrawFn, real: list[Any]) -> Any:
    """A real message with any of its fields set to any value, as a receiver decodes it."""
    message = draw(st.sampled_from(real))
    hints = typing.get_type_hints(type(message))
    changed = {}
    for f in dataclasses.fields(message):
        original = getattr(message, f.name)
        changed[f.name] = draw(st.one_of(st.just(original), values(hints[f.name], original)))
    forged = dataclasses.replace(message, **changed)
    return decode(encode(forged, RUN, "forger", 0), type(message), RUN).body


# ------------------------------------------------------------------ receivers
@dataclasses.dataclass
class Receiver:
    """One role that receives a channel: a message arrives (`send`), the role does its next
    unit of work (`step`), and what it then holds (`state`)."""

    transport: InProcTransport
    send: Callable[[Any], None]
    step: Callable[[], None]
    state: Callable[[], Any]
    # Whether it holds only what the run's own messages can give it.
    sane: Callable[[], bool] = lambda: True
    close: Callable[[], None] = lambda: None


def refused(transport: InProcTransport, channel: Channel) -> int:
    return transport.counters().get(f"rejected/{channel.value}", 0)


def weights_bytes(tensors: dict[str, torch.Tensor]) -> dict[str, bytes]:
    return {g: t.detach().cpu().numpy().tobytes() for g, t in tensors.items()}


def actor_flow(cfg, scope, model, runs) -> Receiver:
    t = InProcTransport(scope=scope)
    actor = ActorDriver(cfg, 0, t)

    def state() -> Any:
        r = actor.role
        return sorted(actor._granted.items()), r.sent_to, r.env_steps, actor.paused

    sane = lambda: set(actor._granted) <= set(range(scope.buffers))  # noqa: E731
    return Receiver(t, lambda m: t.publish(Channel.FLOW, m), actor.step, state, sane)


def policy_copy(kind: type) -> Callable[..., Receiver]:
    def build(cfg, scope, model, runs) -> Receiver:
        t = InProcTransport(scope=scope)
        role = kind(cfg, 0, t).role

        def state() -> Any:
            params = torch.nn.utils.parameters_to_vector(role.policy.parameters())
            return role.copy.incarnation, role.version, params.detach().numpy().tobytes()

        sane = lambda: role.version <= scope.max_version  # noqa: E731
        return Receiver(t, lambda m: t.publish(Channel.POLICY, m), role.update, state, sane)

    return build


def buffer_inserts(cfg, scope, model, runs) -> Receiver:
    t = InProcTransport(scope=scope)
    role = BufferDriver(cfg, 0, t).role

    def state() -> Any:
        r = role.replay
        stored = (r.obs, r.next_obs, r.action, r.reward, r.terminated, r.truncated)
        return r.inserted, r.size, [a.tobytes() for a in stored]

    def sane() -> bool:
        r = role.replay
        return set(np.unique(r.terminated)) | set(np.unique(r.truncated)) <= {0, 1}

    return Receiver(t, lambda m: t.publish(Channel.TRANSITIONS, m, 0), role.step, state, sane)


def buffer_answers(cfg, scope, model, runs) -> Receiver:
    t = InProcTransport(scope=scope)
    role = BufferDriver(cfg, 0, t).role
    role.replay.add(chunk(np.random.default_rng(0), 100))  # past min_fill
    replies: list[Any] = []

    def send(m: BatchRequest) -> None:
        reply = t.request(Channel.BATCH, 0, m)()
        if reply is not None:
            replies.append([a.tobytes() for a in reply.batch or ()])

    def state() -> Any:
        return role.sampled, str(role.rng.bit_generator.state), replies

    return Receiver(t, send, lambda: None, state)


def learner(cfg, scope, model, runs) -> tuple[InProcTransport, Any, list[Gradients]]:
    """Learner 1 in its own process, on weights `model` holds, and the gradients it sends."""
    t = InProcTransport(scope=scope)
    role = LearnerDriver(cfg, 1, t).role
    sent = t.subscribe(Channel.GRADIENTS)
    t.publish(Channel.WEIGHTS, weights(model), 0)
    role.update()
    return t, role, sent


def learner_batches(cfg, scope, model, runs) -> Receiver:
    t, role, sent = learner(cfg, scope, model, runs)
    replies: list[BatchReply] = []  # what answers its next requests, in turn
    t.serve(Channel.BATCH, 0, lambda request: replies.pop(0))
    now = [0.0]
    role.clock = lambda: now[0]
    gradients: list[Any] = []

    def step() -> None:
        """A step per reply: one refused is no batch, and leaves nothing computed."""
        while replies:
            now[0] += 2 * PACE_TIMEOUT_S  # it computes again on the weights it holds
            role.step()
        gradients.extend(g.critic.tobytes() for g in sent.drain())

    return Receiver(t, replies.append, step, lambda: (role.steps, role.rejected, gradients))


def learner_weights(cfg, scope, model, runs) -> Receiver:
    t, role, _ = learner(cfg, scope, model, runs)

    def state() -> Any:
        m = role.model
        return m.incarnation, m.version, weights_bytes(m.weights())

    sane = lambda: role.model.version <= scope.max_version  # noqa: E731
    return Receiver(t, lambda m: t.publish(Channel.WEIGHTS, m, 0), role.update, state, sane)


def owner_gradients(cfg, scope, model, runs) -> Receiver:
    t = InProcTransport(scope=scope)
    env = builder.make_env(cfg.env)
    own = builder.build_model(cfg, env, torch.device("cpu"))
    env.close()
    own.incarnation = 1
    role = builder.build_owner(cfg, own, t, cfg.topology.learners)

    def state() -> Any:
        return role.version, role.stale_dropped, role.rejected, weights_bytes(own.weights())

    def sane() -> bool:
        return all(bool(torch.isfinite(w).all()) for w in own.weights().values())

    return Receiver(t, lambda m: t.publish(Channel.GRADIENTS, m), role.step, state, sane)


def learner_groups(cfg, scope, model, runs) -> Receiver:
    """A learner outside a group (owner.combine allreduce) hearing who forms the next one;
    its collective forms nothing, so what it holds is what it heard."""
    t = InProcTransport(scope=scope)
    own = builder.build_model(cfg, builder.make_env(cfg.env), torch.device("cpu"))
    opt = DSACOptimizer(own, total_updates=10)
    role = builder.build_reducing_learner(cfg, 1, own, opt, t, SoloCollective())

    def sane() -> bool:
        return role._seen[1] <= 2**53 and not role.members

    return Receiver(t, lambda m: t.publish(Channel.GROUP, m), role.step, lambda: role._seen, sane)


def owner_ready(cfg, scope, model, runs) -> Receiver:
    """Learner 0's coordinator (in the owner's process) hearing who is ready."""
    t = InProcTransport(scope=scope)
    coordinator = GroupCoordinator(t, cfg.topology.learners, port=5, clock=lambda: 0.0)
    sane = lambda: set(coordinator.ready()) <= set(range(1, scope.learners))  # noqa: E731
    return Receiver(
        t, lambda m: t.publish(Channel.READY, m), coordinator.poll, coordinator.ready, sane
    )


def launcher(channel: Channel) -> Callable[..., Receiver]:
    """The leader's launcher: a recorder writing the run's record, and its liveness."""

    def build(cfg, scope, model, runs) -> Receiver:
        t = InProcTransport(scope=Scope.of(cfg))  # as the launcher's: no env, no arrays
        root = runs / f"launcher-{next(RUN_DIRS)}"
        run_dir = RunDir(root, resume=False)
        recorder = Recorder(cfg, run_dir, t)
        liveness = Liveness(5.0, 120.0)
        beats = t.subscribe(Channel.HEARTBEAT)
        control = t.subscribe(Channel.CONTROL)
        commands: list[str] = []

        def step() -> None:
            got = beats.drain()
            liveness.observe(got, now=1.0)
            for hb in got:
                recorder.observe(hb.role, hb.index, hb.counters)
            recorder.poll()
            commands.extend(c.command for c in control.drain())

        def state() -> Any:
            lines = (root / "events.jsonl").read_text().splitlines()
            events = [{k: v for k, v in json.loads(e).items() if k != "time"} for e in lines]
            rows = [r.split(",", 1)[1] for r in (root / "metrics.csv").read_text().splitlines()]
            alive = {n: (b.pid, b.state) for n, b in liveness._beats.items()}
            record = (recorder.updates, recorder.env_steps, recorder.budget_reached())
            return record, recorder.recent_returns, events, rows, alive, commands

        def sane() -> bool:
            names = {f"{r}:{i}" for r in ROLES for i in range(scope.count(r))}
            return recorder.updates <= scope.max_version and set(liveness._beats) <= names

        send = lambda m: t.publish(channel, m)  # noqa: E731
        return Receiver(t, send, step, state, sane, run_dir.close)

    return build


def monitor(channel: Channel) -> Callable[..., Receiver]:
    """pabal-monitor with the run's config: what its tracker shows."""

    def build(cfg, scope, model, runs) -> Receiver:
        t = InProcTransport(scope=Scope.of(cfg))
        sub = t.subscribe(channel)
        tracker = Tracker(RUN, 0.0)
        observe = {
            Channel.HEARTBEAT: lambda m: tracker.observe(m, 1.0),
            Channel.EVAL: lambda m: tracker.observe_eval(m, 1.0),
            Channel.EPISODES: tracker.observe_episode,
        }[channel]

        def step() -> None:
            for got in sub.drain():
                observe(got)

        def state() -> Any:
            snap = tracker.snapshot(2.0)
            return snap.processes, snap.totals, snap.eval, snap.episodes

        sane = lambda: all(p.role in ROLES for p in tracker.snapshot(2.0).processes)  # noqa: E731
        return Receiver(t, lambda m: t.publish(channel, m), step, state, sane)

    return build


def worker_control(cfg, scope, model, runs) -> Receiver:
    """A worker's loop, which ends on a command that ends the run."""
    t = InProcTransport(scope=scope)
    control = t.subscribe(Channel.CONTROL)
    commands: list[list[str]] = []

    def step() -> None:
        commands.append([c.command for c in control.drain()])

    sane = lambda: all(c in (STOP, FINISH) for drained in commands for c in drained)  # noqa: E731
    return Receiver(t, lambda m: t.publish(Channel.CONTROL, m), step, lambda: commands, sane)


# ------------------------------------------------------------------ real messages
def chunk(rng: np.random.Generator, n: int, actor: int = 0) -> TransitionChunk:
    obs = rng.standard_normal((n, 3)).astype(np.float32)
    done = np.zeros(n, np.uint8)
    done[-1] = 1
    action = rng.uniform(-2, 2, (n, 1)).astype(np.float32)
    reward = -rng.random(n).astype(np.float32)
    return TransitionChunk(actor, obs, action, reward, obs[::-1].copy(), done, np.zeros_like(done))


def weights(model: DSACModel, version: int = 0, groups=DSACModel.GROUPS) -> WeightsMessage:
    arrays = {g: w.numpy().copy() for g, w in model.weights(groups).items()}
    return WeightsMessage(model.incarnation, version, arrays)


def gradient(model: DSACModel, rng: np.random.Generator, policy: bool) -> Gradients:
    def noise(group: str) -> np.ndarray:
        return (1e-3 * rng.standard_normal(model.flat[group].numel())).astype(np.float32)

    return Gradients(
        learner=int(rng.integers(2)),
        incarnation=1,
        version=0,
        round=0,
        samples=16,
        critic=noise("critic"),
        policy=noise("policy") if policy else None,
        log_alpha=noise("log_alpha") if policy else None,
        batch_mean_std=np.ones(model.flat["mean_std"].numel(), np.float32),
        stats={metrics.CRITIC_LOSS: 1.0},
    )


def batch(rng: np.random.Generator, n: int = 16) -> BatchReply:
    c = chunk(rng, n)
    return BatchReply(Batch(c.obs, c.action, c.reward, c.next_obs, c.terminated.astype(np.float32)))


def real_messages(channel: Channel, model: DSACModel) -> dict[str, list[Any]]:
    """What each receiver of `channel` really gets, in order, by receiver."""
    rng = np.random.default_rng(1)
    policy = [weights(model, v, ("policy",)) for v in (0, 3)]
    beat = Heartbeat("actor", 1, "h", 4242, "running", 3.0, 0, {"env_steps": 10.0})
    owner_beat = Heartbeat("owner", 0, "h", 7, "running", 3.0, 0, {"updates": 12.0})
    episodes = [EpisodeMessage(1, 50, -3.5, 50), EpisodeMessage(0, 100, -2.5, 50, "success")]
    return {
        Channel.FLOW: {"actor": [FlowMessage(0, 64), FlowMessage(0, 0), FlowMessage(0, 40)]},
        Channel.POLICY: {"actor": policy, "evaluator": policy},
        Channel.TRANSITIONS: {"buffer": [chunk(rng, 4), chunk(rng, 1, actor=1), chunk(rng, 7)]},
        Channel.BATCH: {
            "buffer": [BatchRequest(16), BatchRequest(3)],
            "learner": [batch(rng), BatchReply(None), batch(rng)],
        },
        Channel.WEIGHTS: {"learner": [weights(model, 2), weights(model, 5)]},
        Channel.GRADIENTS: {"owner": [gradient(model, rng, p) for p in (True, False, True)]},
        Channel.EPISODES: {"launcher": episodes, "monitor": episodes},
        Channel.EVAL: {
            "launcher": [EvalMessage(100, (-3.0, -1.0), -1.0)],
            "monitor": [EvalMessage(100, (-3.0, -1.0), -1.0)],
        },
        Channel.HEARTBEAT: {"launcher": [beat, owner_beat], "monitor": [beat, owner_beat]},
        Channel.CONTROL: {"worker": [Control(STOP)], "launcher": [Control(STOP)]},
        Channel.GROUP: {
            "learner": [GroupMessage(1, 1, (0,), 5000), GroupMessage(1, 3, (0, 1), 5001)]
        },
        Channel.READY: {"owner": [ReadyMessage(1), ReadyMessage(1)]},
    }[channel]


RECEIVERS: dict[Channel, dict[str, Callable[..., Receiver]]] = {
    Channel.FLOW: {"actor": actor_flow},
    Channel.POLICY: {"actor": policy_copy(ActorDriver), "evaluator": policy_copy(EvaluatorDriver)},
    Channel.TRANSITIONS: {"buffer": buffer_inserts},
    Channel.BATCH: {"buffer": buffer_answers, "learner": learner_batches},
    Channel.WEIGHTS: {"learner": learner_weights},
    Channel.GRADIENTS: {"owner": owner_gradients},
    Channel.EPISODES: {
        "launcher": launcher(Channel.EPISODES),
        "monitor": monitor(Channel.EPISODES),
    },
    Channel.EVAL: {"launcher": launcher(Channel.EVAL), "monitor": monitor(Channel.EVAL)},
    Channel.HEARTBEAT: {
        "launcher": launcher(Channel.HEARTBEAT),
        "monitor": monitor(Channel.HEARTBEAT),
    },
    Channel.CONTROL: {"worker": worker_control, "launcher": launcher(Channel.CONTROL)},
    Channel.GROUP: {"learner": learner_groups},
    Channel.READY: {"owner": owner_ready},
}


def test_every_channel_and_every_receiver_is_covered():
    """Each receiver of the table (a request's asker receives the reply); every role's worker
    loop reads the control channel."""
    assert set(RECEIVERS) == set(CHANNELS)
    for channel, spec in CHANNELS.items():
        who = {*spec.receivers, *(spec.senders if spec.reply else ())}
        if channel is Channel.CONTROL:
            who = {"worker" if r in ROLES else r for r in who}
        assert set(RECEIVERS[channel]) == who, channel


# ------------------------------------------------------------------ the properties
def forge_and_feed(data, channel: Channel, who: str, cfg, scope, model, runs) -> None:
    """Forgeries among the real messages, against the real messages alone."""
    real = real_messages(channel, model)[who]
    build = RECEIVERS[channel][who]
    forged = data.draw(st.lists(forgeries(real), min_size=1, max_size=4), label="forged")
    checked = receiver_scope(who, cfg, scope)
    faults = [CHANNELS[channel].fault(f, checked) for f in forged]
    wrong = [f for f, why in zip(forged, faults, strict=True) if why is not None]
    taken = [f for f, why in zip(forged, faults, strict=True) if why is None]
    places = data.draw(
        st.lists(st.integers(0, len(real)), min_size=len(wrong), max_size=len(wrong))
    )
    mixed: list[Any] = list(real)
    for place, f in sorted(zip(places, wrong, strict=True), key=lambda p: -p[0]):
        mixed.insert(place, f)

    alone, fed = build(cfg, scope, model, runs), build(cfg, scope, model, runs)
    try:
        for m in real:
            alone.send(m)
            alone.step()
        for m in mixed:
            fed.send(m)
            if any(m is r for r in real):
                fed.step()  # as often as the real ones alone: what it does, not how often
        alone.step()  # and once more, for what came last
        fed.step()
        assert refused(fed.transport, channel) == len(wrong)
        assert fed.state() == alone.state(), "a forged value was taken"
        for m in taken:  # could be genuine: taken as such, and nothing breaks
            fed.send(m)
            fed.step()
            assert fed.sane(), m
    finally:
        alone.close()
        fed.close()


def receiver_scope(who: str, cfg, scope: Scope) -> Scope:
    """The scope the receiver's process checks against."""
    return Scope.of(cfg) if who in ("launcher", "monitor") else scope


CASES = [(c, who) for c, receivers in RECEIVERS.items() for who in receivers]


@pytest.mark.parametrize(("channel", "who"), CASES, ids=[f"{c.value}-{w}" for c, w in CASES])
@EXAMPLES
@given(data=st.data())
def test_forged_messages_change_nothing_and_break_nothing(
    data, channel, who, cfg, scope, model, runs
):
    forge_and_feed(data, channel, who, cfg, scope, model, runs)
