"""Trained policies as small files: the actor network only, plus how it was trained.

A policy file is a `torch.save` of plain containers and one flat float32 tensor (it loads with
`weights_only=True`): the architecture needed to rebuild `TanhGaussianPolicy`, the weights, and
a `trained` record (run name, resolved config, updates, env steps, wall time, last evaluation).
`export_policy` writes one from a run directory's latest checkpoint.
"""

from __future__ import annotations

import argparse
import collections
import io
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from pabal.algo.networks import ACTIVATIONS, TanhGaussianPolicy
from pabal.builder import build_policy, make_env
from pabal.bundled import find_policy
from pabal.checkpoint import CheckpointError, load_best, load_latest
from pabal.config import load_config
from pabal.env.observation import OBS_DIM
from pabal.experiments.numpy_policy import NumpyPolicy
from pabal.inputs import InputError, read_bytes, read_text
from pabal.monitor.summary import summarize
from pabal.roles.policy_copy import load_policy

FORMAT = 1


class PolicyFileError(InputError):
    """A policy file that is missing, unreadable or does not describe a policy; one line."""


@dataclass(frozen=True)
class PolicyFile:
    """A loaded policy file: the network (CPU, eval mode) and its training record."""

    path: Path
    policy: TanhGaussianPolicy
    trained: dict[str, Any]
    fast: NumpyPolicy

    @property
    def obs_dim(self) -> int:
        return cast(torch.nn.Linear, self.policy.net[0]).in_features  # an mlp's first layer

    def fits(self, obs_dim: int) -> bool:
        """Whether the policy can drive an env with `obs_dim` observations: the same size, or a
        policy of the paper's 56-element state in the task reading, whose state starts with it."""
        return obs_dim == self.obs_dim or (self.obs_dim == OBS_DIM and obs_dim > OBS_DIM)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """E[pi(a|s)]: the deterministic action of evaluation and online application."""
        return self.fast.mean_action(obs[..., : self.obs_dim])


def export_policy(run_dir: Path, out: Path, best: bool = False) -> Path:
    """Write the policy of `run_dir`'s latest checkpoint (`best`: the one that did best on the
    validation scenes) to `out` (and `out`.json, readable)."""
    try:
        cfg = load_config(run_dir / "config.yaml")
        summary = summarize(run_dir)
        state = load_latest(run_dir / "checkpoints")
        chosen = load_best(run_dir / "checkpoints") if best else None
    except (InputError, CheckpointError) as exc:  # each names its file
        raise PolicyFileError(str(exc)) from None
    if chosen is None:
        weights, version = state["owner"]["weights"]["policy"].float(), state["owner"]["version"]
    else:
        weights, version = chosen["policy"].float(), chosen["version"]
    env = make_env(cfg.env)  # only for its spaces: the merge env starts SUMO on reset
    try:
        policy = build_policy(cfg, env)
    finally:
        env.close()
    final = summary.final_eval
    trained = {
        "run": cfg.run.name,
        "env": cfg.env.id,
        "env_kwargs": cfg.env.kwargs,
        "mode": cfg.mode,
        "topology": cfg.topology.model_dump(),
        "seed": cfg.run.seed,
        "updates": int(version),
        "trained_updates": int(state["owner"]["version"]),
        "selected": None
        if chosen is None
        else {
            "on": f"validation scenes reset(seed={cfg.eval.first_seed} + i), i < "
            f"{cfg.eval.episodes}",
            "success_rate": float(chosen["success_rate"]),
            "score": float(chosen["score"]),
            "outcomes": dict(collections.Counter(chosen["outcomes"])),
        },
        "env_steps": summary.env_steps,
        "wall_time_s": summary.wall_time_s,
        "sessions": summary.sessions,
        "final_eval_score": None if final is None else final.score,
        "final_outcomes": summary.final_outcomes,
        "config_yaml": read_text(run_dir / "config.yaml"),
    }
    if not load_policy(policy, weights.numpy()):
        raise PolicyFileError(f"{run_dir}: the checkpoint's policy does not fit its config")
    return save_policy(out, policy, trained)


def save_policy(out: Path, policy: TanhGaussianPolicy, trained: dict[str, Any]) -> Path:
    """Write `policy` and its JSON-able `trained` record to `out`, with readable copies beside
    it: the record as `<stem>.json` and the training config as `<stem>.config.yaml`."""
    first = policy.net[0]
    blob = {
        "format": FORMAT,
        "obs_dim": first.in_features,
        "low": (policy.bias - policy.scale).tolist(),
        "high": (policy.bias + policy.scale).tolist(),
        "layers": sum(isinstance(m, torch.nn.Linear) for m in policy.net) - 1,
        "units": first.out_features,
        "activation": _activation_name(policy),
        "policy": torch.nn.utils.parameters_to_vector(policy.parameters()).detach().float(),
        "trained": json.dumps(trained),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, out)
    info = {k: v for k, v in trained.items() if k != "config_yaml"}
    out.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    if "config_yaml" in trained:
        out.with_suffix(".config.yaml").write_text(trained["config_yaml"])
    return out


def _activation_name(policy: TanhGaussianPolicy) -> str:
    act = type(policy.net[1])
    return next(name for name, cls in ACTIVATIONS.items() if cls is act)


def read_policy(path: str | Path) -> PolicyFile:
    """Load a policy file written by `export_policy`: a path, or a bundled policy's name."""
    try:
        path = find_policy(path)
        data = read_bytes(path)
    except InputError as exc:
        raise PolicyFileError(str(exc)) from None
    try:
        blob = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise PolicyFileError(f"{path}: not a PABAL policy file (format {FORMAT})")
        policy = TanhGaussianPolicy(
            int(blob["obs_dim"]),
            torch.tensor(blob["low"], dtype=torch.float32),
            torch.tensor(blob["high"], dtype=torch.float32),
            layers=int(blob["layers"]),
            units=int(blob["units"]),
            activation=str(blob["activation"]),
        )
        trained = json.loads(blob["trained"])
        weights = blob["policy"].numpy()
    except PolicyFileError:
        raise
    except Exception as exc:  # torch's unpickler raises many kinds on a foreign file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PolicyFileError(f"{path}: cannot read a policy file ({first})") from None
    if not load_policy(policy, weights):
        raise PolicyFileError(f"{path}: the weights do not fit the network it describes")
    policy.eval()
    return PolicyFile(path, policy, trained, NumpyPolicy.from_torch(policy))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, help="run directory, e.g. runs/merge-2core-safe")
    parser.add_argument("out", type=Path, help="policy file to write, e.g. policies/dsac-safe.pt")
    parser.add_argument(
        "--best",
        action="store_true",
        help="the policy that did best on the validation scenes (checkpoints/best.pt) instead of "
        "the latest",
    )


def run(args: argparse.Namespace) -> int:
    try:
        out = export_policy(args.run_dir, args.out, best=args.best)
    except PolicyFileError as exc:
        print(f"pabal export: error: {exc}", file=sys.stderr)
        return 2
    info = read_policy(out).trained
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) and {out.with_suffix('.json')}: "
        f"run {info['run']}, {_provenance(info)}"
    )
    return 0


def _provenance(info: dict[str, Any]) -> str:
    """Which policy of the run this is: the latest, or the validation best of a longer run."""
    trained = f"{info['trained_updates']} updates and {info['env_steps']} env steps trained"
    if info.get("selected") is None:
        return f"the policy after {trained}"
    chosen = info["selected"]
    on = f"{chosen['success_rate']:.0%} success, score {chosen['score']:.1f}"
    return f"the validation best ({on}) at {info['updates']} updates, of {trained}"
