"""DSAC math: loss by hand, clipping, alpha, polyak, and the learner/owner split."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest
import torch

from pabal.algo.dsac import (
    DSACModel,
    DSACOptimizer,
    average_gradients,
    compute_gradients,
    cosine_lr,
    gaussian_td_loss,
)
from pabal.config import AlgoConfig
from pabal.messages import Batch

LOW, HIGH = torch.tensor([-2.0, -1.0]), torch.tensor([2.0, 1.0])


def make_model(**algo) -> DSACModel:
    torch.manual_seed(0)
    cfg = AlgoConfig(hidden_layers=2, hidden_units=32, **algo)
    return DSACModel(3, LOW, HIGH, cfg)


def make_batch(n: int = 64, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, 3, generator=g),
        action=torch.rand(n, 2, generator=g) * 2 - 1,
        reward=torch.randn(n, generator=g),
        next_obs=torch.randn(n, 3, generator=g),
        terminated=(torch.rand(n, generator=g) < 0.1).float(),
    )


def test_loss_value_by_hand():
    q = torch.tensor([1.0, 0.0], requires_grad=True)
    std = torch.tensor([2.0, 1.0], requires_grad=True)
    y = torch.tensor([3.0, 10.0])
    loss = gaussian_td_loss(q, std, y, y, bound=5.0)
    # element 0: (1-3)^2/8 + (1-3)^2/8 + log 2 ; element 1: 100/2 + (0-5)^2/2 + log 1 (clipped)
    expected = ((0.5 + 0.5 + math.log(2)) + (50.0 + 12.5)) / 2
    assert loss.item() == pytest.approx(expected, rel=1e-6)


def test_loss_gradients_by_hand():
    q = torch.tensor([0.0], requires_grad=True)
    std = torch.tensor([2.0], requires_grad=True)
    y = torch.tensor([10.0])
    gaussian_td_loss(q, std, y, y, bound=3.0).backward()
    # dL/dq = (q - y)/sigma^2 uses the unclipped target; dL/dsigma sees y clipped to q + 3
    assert q.grad.item() == pytest.approx(-10.0 / 4.0)
    assert std.grad.item() == pytest.approx(-(3.0**2) / 2.0**3 + 1 / 2.0)


def test_target_clipping_bounds_std_gradient():
    q = torch.zeros(1, requires_grad=True)
    std = torch.ones(1, requires_grad=True)
    far, near = torch.tensor([1e6]), torch.tensor([3.0])
    gaussian_td_loss(q, std, near, far, bound=3.0).backward()
    clipped = std.grad.clone()
    std.grad = None
    gaussian_td_loss(q, std, near, near, bound=3.0).backward()
    assert torch.equal(clipped, std.grad)


@pytest.mark.parametrize("name", ["dsac", "dsac-t"])
def test_compute_gradients_changes_nothing(name):
    model = make_model(name=name)
    before = {g: w.clone() for g, w in model.weights().items()}
    grads = compute_gradients(model, make_batch(), torch.Generator().manual_seed(1))
    assert grads.version == 0 and grads.policy is not None and grads.log_alpha is not None
    assert grads.critic.abs().sum() > 0 and grads.policy.abs().sum() > 0
    for g, w in model.weights().items():
        assert torch.equal(w, before[g]), g


def test_policy_gradients_only_every_delay():
    model = make_model(delay=2)
    model.version = 1
    grads = compute_gradients(model, make_batch())
    assert grads.policy is None and grads.log_alpha is None


def test_policy_loss_does_not_touch_critic_gradient():
    """The actor's backward must not leak into the critic's gradient."""
    model = make_model()
    g1 = compute_gradients(model, make_batch(), torch.Generator().manual_seed(3))
    model.version = 1  # an off-delay step computes the critic gradient alone
    g2 = compute_gradients(model, make_batch(), torch.Generator().manual_seed(3))
    assert torch.allclose(g1.critic, g2.critic)


def test_alpha_rises_when_entropy_is_below_target():
    model = make_model(target_entropy=50.0, alpha_lr={"start": 0.1, "end": 0.1})
    opt = DSACOptimizer(model, total_updates=10)
    alpha0 = model.alpha.item()
    opt.apply(compute_gradients(model, make_batch()))
    assert model.alpha.item() > alpha0


def test_alpha_falls_when_entropy_is_above_target():
    model = make_model(target_entropy=-50.0, alpha_lr={"start": 0.1, "end": 0.1})
    opt = DSACOptimizer(model, total_updates=10)
    alpha0 = model.alpha.item()
    opt.apply(compute_gradients(model, make_batch()))
    assert model.alpha.item() < alpha0


def test_polyak_update_of_targets():
    model = make_model(tau=0.25, delay=1)
    opt = DSACOptimizer(model, total_updates=10)
    flat = model.flat
    target_before = flat["target_critic"].data.detach().clone()
    opt.apply(compute_gradients(model, make_batch()))
    online = flat["critic"].data.detach()
    expected = 0.75 * target_before + 0.25 * online
    assert torch.allclose(flat["target_critic"].data, expected, atol=1e-6)
    assert model.version == 1


def test_targets_hold_between_delays():
    model = make_model(delay=2)
    opt = DSACOptimizer(model, total_updates=10)
    opt.apply(compute_gradients(model, make_batch()))
    target = model.flat["target_critic"].data.detach().clone()
    opt.apply(compute_gradients(model, make_batch(seed=1)))  # version 1: critic only
    assert torch.equal(model.flat["target_critic"].data, target)


def test_owner_apply_moves_weights_like_adam():
    model = make_model(critic_lr={"start": 1e-2, "end": 1e-2})
    opt = DSACOptimizer(model, total_updates=10)
    before = model.flat["critic"].data.detach().clone()
    grads = compute_gradients(model, make_batch())
    opt.apply(grads)
    step = model.flat["critic"].data.detach() - before
    # Adam's first step is lr * sign(g) (up to eps) for every coordinate with a gradient
    nonzero = grads.critic.abs() > 1e-6
    assert torch.allclose(step[nonzero], -1e-2 * grads.critic[nonzero].sign(), atol=1e-4)


def test_cosine_schedule():
    assert cosine_lr(1.0, 0.1, 0, 100) == pytest.approx(1.0)
    assert cosine_lr(1.0, 0.1, 50, 100) == pytest.approx(0.55)
    assert cosine_lr(1.0, 0.1, 100, 100) == pytest.approx(0.1)
    assert cosine_lr(1.0, 0.1, 500, 100) == pytest.approx(0.1)


def test_dsac_t_running_std_initialises_then_tracks():
    model = make_model(name="dsac-t", tau=0.5)
    opt = DSACOptimizer(model, total_updates=10)
    assert (model.mean_std == 0).all()
    g = compute_gradients(model, make_batch())
    opt.apply(g)
    assert torch.allclose(model.mean_std, g.batch_mean_std)
    first = model.mean_std.clone()
    g2 = compute_gradients(model, make_batch(seed=5))
    opt.apply(g2)
    assert torch.allclose(model.mean_std, 0.5 * first + 0.5 * g2.batch_mean_std)


def test_policy_log_prob_matches_change_of_variables():
    model = make_model()
    obs = torch.randn(5, 3)
    torch.manual_seed(0)
    action, log_prob = model.policy.sample(obs, torch.Generator().manual_seed(0))
    mean, log_std = model.policy(obs)
    pre = torch.atanh(
        ((action - model.policy.bias) / model.policy.scale).clamp(-0.999999, 0.999999)
    )
    base = torch.distributions.Normal(mean, log_std.exp()).log_prob(pre).sum(-1)
    jac = torch.log(model.policy.scale * (1 - torch.tanh(pre) ** 2)).sum(-1)
    assert torch.allclose(log_prob, base - jac, atol=1e-3)
    assert (action >= LOW).all() and (action <= HIGH).all()


def test_bf16_gradients_close_to_fp32():
    batch = make_batch(256)
    g32 = compute_gradients(make_model(), batch, torch.Generator().manual_seed(0))
    g16 = compute_gradients(make_model(precision="bf16"), batch, torch.Generator().manual_seed(0))
    cos = torch.nn.functional.cosine_similarity(g32.critic, g16.critic, dim=0)
    assert cos > 0.95


def test_wire_tensor_views_read_only_arrays_quietly():
    import warnings

    import numpy as np

    from pabal.algo.flat import wire_tensor

    a = np.frombuffer(np.arange(4, dtype=np.float32).tobytes(), dtype=np.float32)
    assert not a.flags.writeable
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = wire_tensor(a)
    assert t.tolist() == [0.0, 1.0, 2.0, 3.0]


@pytest.mark.parametrize("name", ["dsac", "dsac-t"])
@pytest.mark.parametrize("sizes", [[64], [40, 24], [22, 21, 21]])
def test_the_weighted_mean_of_shares_is_the_whole_batch_gradient(monkeypatch, name, sizes):
    """What sync learners rely on: shares of a batch, averaged by size, give the gradients of
    the batch (with the sampling noise held at zero, since shares draw their own)."""
    model, batch = make_model(name=name), make_batch(64)
    model.mean_std.data.fill_(1.5)  # DSAC-T's running sigma, past its first (per-batch) value
    monkeypatch.setattr(torch, "randn", lambda shape, **kw: torch.zeros(shape))
    whole = compute_gradients(model, batch, step=0)
    bounds = torch.tensor([0, *sizes]).cumsum(0).tolist()
    shares = [Batch(*(x[a:b] for x in batch)) for a, b in itertools.pairwise(bounds)]
    mean = average_gradients([compute_gradients(model, b, step=0) for b in shares], sizes)
    for group in ("critic", "policy", "log_alpha", "batch_mean_std"):
        assert torch.allclose(getattr(mean, group), getattr(whole, group), atol=1e-5), group


def test_gradients_of_different_rounds_are_not_averaged():
    model, batch = make_model(), make_batch(8)
    a = compute_gradients(model, batch, step=0)
    model.version += 1
    b = compute_gradients(model, batch, step=0)
    with pytest.raises(ValueError, match="rounds"):
        average_gradients([a, b], [8, 8])
    one_round = average_gradients([a, dataclasses.replace(b, round=a.round)], [8, 8])
    assert one_round.version == a.version  # shares of one round: the oldest weights used
