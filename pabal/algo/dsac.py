"""Distributional Soft Actor-Critic, split the way PABAL runs it.

`DSACModel` holds every network as flat parameter groups. `compute_gradients` is a learner's job:
one batch in, flat gradients out, nothing changed. `DSACOptimizer` is the parameter owner's job:
apply gradients with Adam and cosine-annealed learning rates, adjust alpha, move the targets.

Two variants:
  dsac    DSAC-v1: one value distribution, a sampled target return, a fixed TD bound b.
  dsac-t  DSAC-T: twin value distributions (the one with the smaller mean makes the target),
          expected-value substitution in the mean's loss, an adaptive bound 3 x the running mean
          of sigma, and the critic loss weighted by that running mean squared.

Equation references are to the merge paper (Kong et al.): the return-distribution loss J_Z,
the policy objective J_actor, the temperature objective J(alpha) and the target update with tau.
"""

from __future__ import annotations

import math
from typing import Any, TypedDict

import torch
from torch import nn

from pabal import metrics
from pabal.algo.flat import FlatParams
from pabal.algo.networks import DistributionalCritic, TanhGaussianPolicy
from pabal.config import AlgoConfig
from pabal.messages import Batch, Gradients

# Sampled target returns use noise clipped to this many standard deviations.
SAMPLE_CLIP = {"dsac": 2.0, "dsac-t": 3.0}
# Numerical guard of DSAC-T's loss weight (sigma_bar^2 + eps).
DSACT_EPS = 0.1


class _NetShape(TypedDict):
    """The hidden layers every network of the model shares (keywords of its constructor)."""

    layers: int
    units: int
    activation: str


class DSACModel(nn.Module):
    """Policy, value distribution(s), their targets and log(alpha), with a weight version."""

    GROUPS = ("policy", "critic", "target_policy", "target_critic", "log_alpha", "mean_std")

    def __init__(
        self, obs_dim: int, low: torch.Tensor, high: torch.Tensor, cfg: AlgoConfig
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.twin = cfg.name == "dsac-t"
        net = _NetShape(layers=cfg.hidden_layers, units=cfg.hidden_units, activation=cfg.activation)
        self.policy = TanhGaussianPolicy(obs_dim, low, high, **net)
        self.target_policy = TanhGaussianPolicy(obs_dim, low, high, **net)
        n_critics = 2 if self.twin else 1
        act_dim = low.numel()
        self.critics = nn.ModuleList(
            DistributionalCritic(obs_dim, act_dim, min_std=cfg.min_std, **net)
            for _ in range(n_critics)
        )
        self.target_critics = nn.ModuleList(
            DistributionalCritic(obs_dim, act_dim, min_std=cfg.min_std, **net)
            for _ in range(n_critics)
        )
        self.target_policy.load_state_dict(self.policy.state_dict())
        self.target_critics.load_state_dict(self.critics.state_dict())
        self.log_alpha = nn.Parameter(torch.tensor([math.log(cfg.init_alpha)]))
        # DSAC-T's running mean of sigma per critic; 0 (never a real sigma) until the first batch.
        self.mean_std = nn.Parameter(torch.zeros(n_critics), requires_grad=False)
        self.version = 0
        self.incarnation = 0  # which life of the parameter owner the version belongs to
        self._flatten()

    def _flatten(self) -> None:
        for m in (self.target_policy, self.target_critics, self.mean_std):
            m.requires_grad_(False)
        self.flat = {
            "policy": FlatParams(self.policy),
            "critic": FlatParams(self.critics),
            "target_policy": FlatParams(self.target_policy),
            "target_critic": FlatParams(self.target_critics),
            "log_alpha": FlatParams(self.log_alpha),
            "mean_std": FlatParams(self.mean_std),
        }

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def weights(self, groups: tuple[str, ...] = GROUPS) -> dict[str, torch.Tensor]:
        """Flat weight vectors by group (views: copy before the owner's next update)."""
        return {g: self.flat[g].data.detach() for g in groups}

    def load_weights(
        self, weights: dict[str, torch.Tensor], version: int, incarnation: int | None = None
    ) -> None:
        """Load some or all groups, and take the version (and incarnation) they belong to."""
        for g, values in weights.items():
            self.flat[g].load(values.to(self.flat[g].data.device))
        self.version = version
        if incarnation is not None:
            self.incarnation = incarnation


def compute_gradients(
    model: DSACModel,
    batch: Batch,
    generator: torch.Generator | None = None,
    step: int | None = None,
) -> Gradients:
    """A learner's step: the gradients of J_Z, J_actor and J(alpha) on one batch.

    The policy and alpha gradients come with every `delay`-th `step`: the caller's own count of
    gradients (the model's version by default). A learner counts its own, because the versions
    it receives skip: with several learners or a publish interval above one, every version a
    learner sees could be a multiple of the delay, and the delay would never apply.
    """
    cfg = model.cfg
    update_policy = (model.version if step is None else step) % cfg.delay == 0
    for g in ("critic", "policy", "log_alpha"):
        model.flat[g].zero_grad()
    with _autocast(model, cfg):
        critic_loss, stats, mean_std = _critic_loss(model, batch, generator)
    critic_loss.backward(inputs=model.flat["critic"].params)
    policy_grad = alpha_grad = None
    if update_policy:
        with _autocast(model, cfg):
            policy_loss, alpha_loss, policy_stats = _policy_losses(model, batch, generator)
        policy_loss.backward(inputs=model.flat["policy"].params)
        alpha_loss.backward(inputs=model.flat["log_alpha"].params)
        stats |= policy_stats
        policy_grad = model.flat["policy"].grad.clone()
        alpha_grad = model.flat["log_alpha"].grad.clone()
    return Gradients(
        learner=0,
        incarnation=model.incarnation,
        version=model.version,
        round=model.version,
        samples=len(batch.reward),
        critic=model.flat["critic"].grad.clone(),
        policy=policy_grad,
        log_alpha=alpha_grad,
        batch_mean_std=mean_std,
        stats=stats,
    )


def average_gradients(grads: list[Gradients], samples: list[int]) -> Gradients:
    """The gradients of the mean loss over the union of the batches: each loss is a batch
    mean, so that is the sample-weighted mean of the batches' gradients (one round only; its
    shares may come from weights up to `owner.rounds_in_flight - 1` versions apart)."""
    rounds = {g.round for g in grads}
    if len(rounds) != 1 or len({g.policy is None for g in grads}) != 1:
        raise ValueError(f"cannot average gradients of rounds {sorted(rounds)}")
    w = torch.tensor(samples, dtype=torch.float32) / sum(samples)

    def mean(tensors: list[torch.Tensor | None]) -> torch.Tensor:
        present = [t for t in tensors if t is not None]
        if len(present) != len(tensors):
            raise ValueError("cannot average gradients with and without a policy part")
        stacked = torch.stack(present)
        return (stacked * w.to(stacked.device).view(-1, *[1] * (stacked.dim() - 1))).sum(0)

    with_policy = grads[0].policy is not None
    keys = {k for g in grads for k in g.stats}
    stats = {
        k: sum(float(wi) * g.stats[k] for wi, g in zip(w, grads, strict=True) if k in g.stats)
        / sum(float(wi) for wi, g in zip(w, grads, strict=True) if k in g.stats)
        for k in keys
    }
    return Gradients(
        learner=grads[0].learner,
        incarnation=grads[0].incarnation,
        version=min(g.version for g in grads),
        round=grads[0].round,
        samples=sum(samples),
        critic=mean([g.critic for g in grads]),
        policy=mean([g.policy for g in grads]) if with_policy else None,
        log_alpha=mean([g.log_alpha for g in grads]) if with_policy else None,
        batch_mean_std=mean([g.batch_mean_std for g in grads]),
        stats=stats,
    )


def _autocast(model: DSACModel, cfg: AlgoConfig) -> torch.autocast:
    device = model.log_alpha.device.type
    return torch.autocast(device, dtype=torch.bfloat16, enabled=cfg.precision == "bf16")


def _target_returns(
    model: DSACModel, batch: Batch, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Expected and sampled soft target returns y_q, y_z from the target networks."""
    cfg = model.cfg
    with torch.no_grad():
        next_action, next_log_prob = model.target_policy.sample(batch.next_obs, generator)
        outs = [c(batch.next_obs, next_action) for c in model.target_critics]
        if model.twin:  # the distribution with the smaller mean forms the target
            pick = outs[0][0] <= outs[1][0]
            q_next = torch.where(pick, outs[0][0], outs[1][0])
            std_next = torch.where(pick, outs[0][1], outs[1][1])
        else:
            q_next, std_next = outs[0]
        clip = SAMPLE_CLIP[cfg.name]
        noise = torch.randn(q_next.shape, generator=generator, device=q_next.device)
        z_next = q_next + std_next * noise.clamp(-clip, clip)
        alive = cfg.gamma**cfg.n_step * (1.0 - batch.terminated)
        reward = batch.reward / cfg.reward_scale
        entropy_bonus = model.alpha * next_log_prob
        y_q = reward + alive * (q_next - entropy_bonus)
        y_z = reward + alive * (z_next - entropy_bonus)
    return y_q, y_z


def _critic_loss(
    model: DSACModel, batch: Batch, generator: torch.Generator | None
) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
    """J_Z: the KL between the clipped target distribution and Z_w, as a std-weighted loss."""
    cfg = model.cfg
    y_q, y_z = _target_returns(model, batch, generator)
    total = torch.zeros((), device=y_q.device)
    stds = []
    for i, critic in enumerate(model.critics):
        q, std = critic(batch.obs, batch.action)
        stds.append(std.detach().mean())
        if model.twin:
            sigma_bar = _running_mean_std(model, i, stds[-1])
            loss = gaussian_td_loss(q, std, y_q, y_z, 3.0 * sigma_bar)  # y_q: expected target
            total = total + (sigma_bar.pow(2) + DSACT_EPS) * loss
        else:
            total = total + gaussian_td_loss(q, std, y_z, y_z, cfg.td_bound)
    stats = {
        metrics.CRITIC_LOSS: float(total.detach()),
        metrics.Q_MEAN: float(q.detach().mean()),
        metrics.Q_STD: float(stds[0]),
    }
    return total, stats, torch.stack(stds)


def gaussian_td_loss(
    q: torch.Tensor,
    std: torch.Tensor,
    mean_target: torch.Tensor,
    sample_target: torch.Tensor,
    bound: torch.Tensor | float,
) -> torch.Tensor:
    """The Gaussian return-distribution loss with separate targets for mean and std.

    The mean's gradient is (q - y)/sigma^2 with sigma held fixed; the std sees the target
    clipped to q +- bound with q held fixed, so one outlier cannot blow sigma up:
        L = (q - y)^2 / (2 sg(sigma)^2) + (sg(q) - y_clip)^2 / (2 sigma^2) + log sigma
    """
    q_fixed, std_fixed = q.detach(), std.detach()
    diff = sample_target - q_fixed
    # The same call either way: clamp's overloads take both bounds as tensors or as numbers.
    if isinstance(bound, torch.Tensor):
        clipped = diff.clamp(-bound, bound)
    else:
        clipped = diff.clamp(-bound, bound)
    y_clip = q_fixed + clipped
    mean_term = (q - mean_target).pow(2) / (2 * std_fixed.pow(2))
    std_term = (q_fixed - y_clip).pow(2) / (2 * std.pow(2)) + torch.log(std)
    return (mean_term + std_term).mean()


def _running_mean_std(model: DSACModel, i: int, batch_std: torch.Tensor) -> torch.Tensor:
    value = model.mean_std.detach()[i]
    return batch_std if value <= 0 else value


def _policy_losses(
    model: DSACModel, batch: Batch, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """J_actor = E[alpha log pi - Q(s, a~pi)] and J(alpha) = E[-alpha (log pi + H_target)]."""
    action, log_prob = model.policy.sample(batch.obs, generator)
    qs = [c(batch.obs, action)[0] for c in model.critics]
    q = torch.minimum(*qs) if model.twin else qs[0]
    policy_loss = (model.alpha * log_prob - q).mean()
    target_entropy = _target_entropy(model)
    alpha_loss = -(model.log_alpha * (log_prob.detach() + target_entropy)).mean()
    stats = {
        metrics.POLICY_LOSS: float(policy_loss.detach()),
        metrics.ENTROPY: float(-log_prob.detach().mean()),
        metrics.ALPHA: float(model.alpha),
    }
    return policy_loss, alpha_loss, stats


def _target_entropy(model: DSACModel) -> float:
    cfg = model.cfg
    return cfg.target_entropy if cfg.target_entropy is not None else -float(model.policy.act_dim)


def cosine_lr(start: float, end: float, step: int, total: int) -> float:
    """Cosine annealing from `start` at step 0 to `end` at step `total` (and after)."""
    progress = min(step, total) / max(total, 1)
    return end + 0.5 * (start - end) * (1 + math.cos(math.pi * progress))


class DSACOptimizer:
    """The parameter owner's half: Adam steps, learning-rate schedules, alpha and targets."""

    def __init__(self, model: DSACModel, total_updates: int) -> None:
        self.model = model
        self.total_updates = total_updates
        cfg = model.cfg
        self.schedules = {
            "critic": cfg.critic_lr,
            "policy": cfg.actor_lr,
            "log_alpha": cfg.alpha_lr,
        }
        fused = model.log_alpha.device.type in ("cpu", "cuda")
        self.optimizers = {
            g: torch.optim.Adam([model.flat[g].data], lr=s.start, betas=cfg.adam_betas, fused=fused)
            for g, s in self.schedules.items()
        }
        self.updates = 0

    def apply(self, grads: Gradients) -> None:
        """Apply one learner's gradients; advances the model's version by one."""
        model = self.model
        self._step("critic", grads.critic)
        if grads.policy is not None and grads.log_alpha is not None:
            self._step("policy", grads.policy)
            self._step("log_alpha", grads.log_alpha)
            self._update_targets()
        if model.twin:
            self._update_mean_std(grads.batch_mean_std)
        self.updates += 1
        model.version += 1

    def _step(self, group: str, grad: torch.Tensor) -> None:
        flat = self.model.flat[group]
        flat.grad.copy_(grad)
        schedule = self.schedules[group]
        opt = self.optimizers[group]
        opt.param_groups[0]["lr"] = cosine_lr(
            schedule.start, schedule.end, self.updates, self.total_updates
        )
        opt.step()

    @torch.no_grad()
    def _update_targets(self) -> None:
        """w' <- tau w + (1 - tau) w' and theta' <- tau theta + (1 - tau) theta'."""
        tau = self.model.cfg.tau
        flat = self.model.flat
        flat["target_critic"].data.lerp_(flat["critic"].data, tau)
        flat["target_policy"].data.lerp_(flat["policy"].data, tau)

    @torch.no_grad()
    def _update_mean_std(self, batch_mean_std: torch.Tensor) -> None:
        current = self.model.flat["mean_std"].data
        batch = batch_mean_std.to(current.device, current.dtype)
        tau = self.model.cfg.tau
        current.copy_(torch.where(current <= 0, batch, (1 - tau) * current + tau * batch))

    def state_dict(self) -> dict[str, Any]:
        return {
            "updates": self.updates,
            "optimizers": {g: o.state_dict() for g, o in self.optimizers.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.updates = int(state["updates"])
        for g, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][g])
