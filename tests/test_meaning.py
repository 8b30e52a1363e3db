"""What each message may mean (`fault`, `pabal.messages.Scope`): the values no process of the
run could send, refused where they are received and counted like wire errors."""

from __future__ import annotations

import dataclasses
import threading
from collections import Counter

import numpy as np
import pytest
import torch

from pabal import builder, metrics
from pabal.algo.dsac import compute_gradients
from pabal.env.reward import Outcome
from pabal.messages import (
    MAX_ABS_GRADIENT,
    UNLIMITED_CREDIT,
    Batch,
    BatchReply,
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
from pabal.transport.base import Channel
from pabal.transport.channels import CHANNELS
from pabal.transport.zenoh_transport import INBOUND_LOSSES, ZenohSubscription
from pabal.wire import encode


@pytest.fixture
def cfg(tiny):
    """The issue's 2/1/2 topology on tiny Pendulum (obs 3, action 1, batch 16)."""
    return tiny(topology={"actors": 2, "buffers": 1, "learners": 2})


@pytest.fixture
def scope(cfg) -> Scope:
    return builder.scope(cfg)


def chunk(n: int = 4, **changes) -> TransitionChunk:
    obs, flags = np.zeros((n, 3), np.float32), np.zeros(n, np.uint8)
    c = TransitionChunk(
        0, obs, np.zeros((n, 1), np.float32), np.zeros(n, np.float32), obs, flags, flags
    )
    return dataclasses.replace(c, **changes)


def weights(scope: Scope, names=None, **changes) -> WeightsMessage:
    sizes = scope.shapes.weights
    arrays = {g: np.zeros(sizes[g], np.float32) for g in names or sizes}
    return dataclasses.replace(WeightsMessage(1, 5, arrays), **changes)


def gradients(scope: Scope, **changes) -> Gradients:
    sizes = scope.shapes.weights
    g = Gradients(
        learner=1,
        incarnation=1,
        version=3,
        round=4,
        samples=8,
        critic=np.zeros(sizes["critic"], np.float32),
        policy=np.zeros(sizes["policy"], np.float32),
        log_alpha=np.zeros(1, np.float32),
        batch_mean_std=np.ones(sizes["mean_std"], np.float32),
        stats={metrics.CRITIC_LOSS: 1.0},
    )
    return dataclasses.replace(g, **changes)


def batch(n: int = 16, **changes) -> BatchReply:
    obs = np.zeros((n, 3), np.float32)
    b = Batch(
        obs, np.zeros((n, 1), np.float32), np.zeros(n, np.float32), obs, np.zeros(n, np.float32)
    )
    return BatchReply(b._replace(**changes))


def heartbeat(**changes) -> Heartbeat:
    hb = Heartbeat(
        "actor", 1, "h", 4242, "running", 3.0, 0, {"env_steps": 10.0, "weight_version": -1.0}
    )
    return dataclasses.replace(hb, **changes)


def eval_message(**changes) -> EvalMessage:
    return dataclasses.replace(EvalMessage(100, (-3.0, -1.0), -1.0, ("", "")), **changes)


def real(scope: Scope) -> dict[Channel, list]:
    """Messages the run's processes do send."""
    return {
        Channel.TRANSITIONS: [chunk(1), chunk(scope.max_chunk)],
        Channel.BATCH: [BatchRequest(1), BatchRequest(16), batch(), batch(1), BatchReply(None)],
        Channel.GRADIENTS: [gradients(scope), gradients(scope, policy=None, log_alpha=None)],
        Channel.WEIGHTS: [weights(scope)],
        Channel.POLICY: [weights(scope, ["policy"])],
        Channel.EPISODES: [EpisodeMessage(1, 50, -3.0, 50, "success"), EpisodeMessage(0, 1, 0, 1)],
        Channel.EVAL: [eval_message(), eval_message(score=-3.0, outcomes=())],
        Channel.FLOW: [FlowMessage(0, 0), FlowMessage(0, UNLIMITED_CREDIT)],
        Channel.HEARTBEAT: [
            heartbeat(),
            heartbeat(role="owner", index=0, counters={"updates": 9, "owner/lr_policy": 1e-4}),
            heartbeat(counters={"last_return": -1e6, "learner/q_mean": -3.0, "paused": 5.0}),
        ],
        Channel.CONTROL: [Control("stop"), Control("finish")],
    }


def forged(scope: Scope) -> list[tuple[Channel, object]]:
    """Well-formed messages that mean what no process of the run could send."""
    s = scope
    future = int((s.clock() + 2 * 86400) * 1e6)
    return [
        (Channel.TRANSITIONS, chunk(actor=2)),
        (Channel.TRANSITIONS, chunk(actor=-1)),
        (Channel.TRANSITIONS, chunk(s.max_chunk + 1)),
        (Channel.TRANSITIONS, chunk(0)),
        (Channel.TRANSITIONS, chunk(obs=np.zeros((4, 99), np.float32))),
        (Channel.TRANSITIONS, chunk(reward=np.zeros(3, np.float32))),
        (Channel.TRANSITIONS, chunk(reward=np.zeros((), np.float32))),
        (Channel.TRANSITIONS, chunk(action=np.zeros((4, 1), np.float64))),
        (Channel.TRANSITIONS, chunk(terminated=np.full(4, 255, np.uint8))),
        (Channel.BATCH, BatchRequest(0)),
        (Channel.BATCH, BatchRequest(-1)),
        (Channel.BATCH, BatchRequest(17)),
        (Channel.BATCH, batch(17)),
        (Channel.BATCH, batch(next_obs=np.zeros((16, 2), np.float32))),
        (Channel.BATCH, batch(terminated=np.full(16, 0.5, np.float32))),
        (Channel.GRADIENTS, gradients(s, learner=2)),
        (Channel.GRADIENTS, gradients(s, samples=0)),
        (Channel.GRADIENTS, gradients(s, samples=17)),
        (Channel.GRADIENTS, gradients(s, version=-1)),
        (Channel.GRADIENTS, gradients(s, round=10**12)),
        (Channel.GRADIENTS, gradients(s, incarnation=future)),
        (Channel.GRADIENTS, gradients(s, log_alpha=None)),
        (Channel.GRADIENTS, gradients(s, critic=np.zeros(7, np.float32))),
        (
            Channel.GRADIENTS,
            gradients(
                s, policy=np.full(s.shapes.weights["policy"], 2 * MAX_ABS_GRADIENT, np.float32)
            ),
        ),
        (
            Channel.GRADIENTS,
            gradients(s, critic=np.full(s.shapes.weights["critic"], np.nan, np.float32)),
        ),
        (Channel.GRADIENTS, gradients(s, stats={"owner/updates": 1e9})),
        (Channel.WEIGHTS, weights(s, ["policy"])),  # a learner needs every group
        (Channel.WEIGHTS, weights(s, version=10**9)),
        (Channel.WEIGHTS, weights(s, incarnation=2**62)),
        (
            Channel.WEIGHTS,
            weights(s, groups={**weights(s).groups, "policy": np.zeros(3, np.float32)}),
        ),
        (Channel.POLICY, weights(s)),  # the policy alone goes to actors
        (Channel.POLICY, weights(s, ["policy"], version=10**9)),
        (Channel.POLICY, weights(s, ["policy"], groups={"policy": np.zeros(3, np.float32)})),
        (Channel.EPISODES, EpisodeMessage(2, 50, 0.0, 50)),
        (Channel.EPISODES, EpisodeMessage(0, 50, 0.0, 0)),
        (Channel.EPISODES, EpisodeMessage(0, 10, 0.0, 20)),  # longer than the actor has stepped
        (Channel.EPISODES, EpisodeMessage(0, 500, 0.0, 51)),  # longer than the time limit
        (Channel.EPISODES, EpisodeMessage(0, 50, 0.0, 50, "x" * 10_000)),
        (Channel.EVAL, eval_message(version=-5)),
        (Channel.EVAL, eval_message(returns=(1.0,), outcomes=())),  # eval.episodes is 2
        (Channel.EVAL, eval_message(outcomes=("success",))),
        (
            Channel.EVAL,
            eval_message(outcomes=("success", "won")),
        ),
        (Channel.EVAL, eval_message(score=1e30)),
        (Channel.FLOW, FlowMessage(999, 10**9)),  # crashed every actor
        (Channel.FLOW, FlowMessage(-1, 10**9)),  # sent every transition to transitions/-1
        (Channel.FLOW, FlowMessage(0, -1)),
        (Channel.FLOW, FlowMessage(0, 10**18)),
        (Channel.HEARTBEAT, heartbeat(role="router")),
        (Channel.HEARTBEAT, heartbeat(index=2)),
        (Channel.HEARTBEAT, heartbeat(role="owner", index=1)),
        (Channel.HEARTBEAT, heartbeat(state="dancing")),
        (Channel.HEARTBEAT, heartbeat(pid=0)),
        (Channel.HEARTBEAT, heartbeat(uptime_s=-1.0)),
        (Channel.HEARTBEAT, heartbeat(restarts=-1)),
        (Channel.HEARTBEAT, heartbeat(role="owner", index=0, counters={"updates": 1e12})),
        (Channel.HEARTBEAT, heartbeat(counters={"env_steps": -1e300})),  # crashed the launcher
        (Channel.HEARTBEAT, heartbeat(counters={"rejected/flow": 1e300})),
        (Channel.HEARTBEAT, heartbeat(counters={"weight_version": -2.0})),
        (Channel.CONTROL, Control("noop")),
    ]


def test_what_the_run_sends_is_never_refused(scope):
    for channel, messages in real(scope).items():
        for message in messages:
            assert CHANNELS[channel].fault(message, scope) is None, (channel, message)


def test_what_no_process_could_send_is_refused_with_a_reason(scope):
    for channel, message in forged(scope):
        why = CHANNELS[channel].fault(message, scope)
        assert isinstance(why, str) and why, (channel, message)


def test_a_process_without_an_env_takes_no_arrays(cfg, scope):
    """The launcher and the monitor make no env (`Scope.of`): arrays they never expect."""
    bare = Scope.of(cfg)
    assert CHANNELS[Channel.TRANSITIONS].fault(chunk(), bare) is not None
    assert CHANNELS[Channel.HEARTBEAT].fault(heartbeat(), bare) is None


def test_the_bounds_come_from_the_config(cfg, scope):
    assert (scope.actors, scope.buffers, scope.learners) == (2, 1, 2)
    assert scope.max_chunk == cfg.actor.chunk_size + cfg.algo.n_step - 1
    assert scope.max_batch == 16 and scope.eval_episodes == 2 and scope.episode_steps == 50
    assert scope.max_version > cfg.budget.updates
    assert (scope.shapes.obs_dim, scope.shapes.act_dim) == (3, 1)


def test_the_model_reports_only_statistics_the_owner_takes(cfg, scope):
    env = builder.make_env(cfg.env)
    model = builder.build_model(cfg, env, torch.device("cpu"))
    env.close()
    assert {g: model.flat[g].numel() for g in model.GROUPS} == scope.shapes.weights
    obs = torch.zeros(8, 3)
    b = Batch(obs, torch.zeros(8, 1), torch.zeros(8), obs, torch.zeros(8))
    grads = compute_gradients(model, b, step=0).map(lambda t: t.detach().numpy())
    assert grads.stats.keys() <= metrics.LEARNER_STATS and grads.policy is not None
    assert grads.fault(scope) is None


def test_every_outcome_of_the_merge_env_is_known():
    assert {o.value for o in Outcome} <= metrics.OUTCOMES


def test_building_the_scope_leaves_torchs_random_state_alone(cfg):
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    builder.scope(cfg)
    assert torch.equal(torch.rand(3), expected)


class Sample:
    """What Zenoh hands a subscriber: a key and a payload."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.payload = self
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


def test_the_zenoh_subscription_refuses_and_counts_before_it_tracks_sequences(scope):
    """A forged flow message is counted like a wire error and leaves the sender's sequence as
    it was, so the next genuine message is no gap."""
    counts: Counter[str] = Counter()
    sub = ZenohSubscription(Channel.FLOW, "c", 1 << 20, counts, threading.Event(), lambda: scope)
    for seq, message in enumerate([FlowMessage(999, 10**9), FlowMessage(-1, 10**9)]):
        sub.on_sample(Sample("pabal/c/flow", encode(message, "c", "buffer-0#1", seq)))
    sub.on_sample(Sample("pabal/c/flow", encode(FlowMessage(0, 5), "c", "buffer-0#1", 0)))
    assert sub.drain() == [FlowMessage(0, 5)]
    losses = {k: v for k, v in counts.items() if k.startswith(INBOUND_LOSSES)}
    assert losses == {"rejected/flow": 2, "wire_error/meaning": 2}
