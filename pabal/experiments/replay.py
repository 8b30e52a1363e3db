"""`pabal replay EVAL_DIR --method M --trial N`: one trial of a `pabal eval` run driven again
and written as an animation, so that the failures Table 3 counts can be looked at.

Trial N is the method's N-th trial in scene order (its seed is the table's first seed + N). The
replay uses the evaluation's density and policy files (refused if a policy file has changed
since) and checks that it ends as the recorded trial did: a trial is a deterministic function
of its scene, method and policy.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym

import pabal.env
from pabal.experiments.animation import write_gif
from pabal.experiments.demo import drive
from pabal.experiments.evaluate import (
    SETTINGS_FILE,
    TRIALS_FILE,
    EvalError,
    TrialLog,
    method_driver,
)
from pabal.experiments.methods import BY_NAME
from pabal.experiments.policy_file import read_policy
from pabal.experiments.trials import TrialResult

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


@dataclass(frozen=True)
class Replay:
    recorded: TrialResult
    outcome: str
    steps: int
    interventions: int
    animation_gif: Path

    @property
    def reproduced(self) -> bool:
        r = self.recorded
        return (self.outcome, self.steps, self.interventions) == (
            r.outcome,
            r.steps,
            r.interventions,
        )


def find_trial(eval_dir: Path, method: str, index: int) -> TrialResult:
    """The method's `index`-th trial in scene order."""
    if method not in BY_NAME:
        raise EvalError(f"unknown method {method!r}; choose from {', '.join(BY_NAME)}")
    path = eval_dir / TRIALS_FILE
    if not path.is_file():
        raise EvalError(f"{path}: not found (is {eval_dir} a `pabal eval` output directory?)")
    trials = sorted((t for t in TrialLog.read_trials(path) if t.method == method), key=_seed)
    if not 0 <= index < len(trials):
        raise EvalError(f"{method} has {len(trials)} trials in {path}; --trial {index} is not one")
    return trials[index]


def _seed(trial: TrialResult) -> int:
    return trial.seed


def replay(eval_dir: Path, method: str, index: int, out_dir: Path) -> Replay:
    trial = find_trial(eval_dir, method, index)
    settings = json.loads((eval_dir / SETTINGS_FILE).read_text())
    policies = {}
    for variant, path in settings["policies"].items():
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        if digest != settings["policy_sha256"][variant]:
            raise EvalError(f"{path}: changed since the evaluation; it cannot be replayed")
        policies[variant] = read_policy(Path(path))
    env = gym.make(pabal.env.ENV_ID, density=settings["density"], render_mode="rgb_array")
    try:
        episode = drive(env, method_driver(BY_NAME[method], env, policies), trial.seed)
    finally:
        env.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    gif = out_dir / f"{method}-{index}.gif"
    outcome = episode.info["outcome"]
    title = (
        f"{BY_NAME[method].label}, trial {index} (seed {trial.seed}, {settings['density']}): "
        f"{outcome} at t = {len(episode.trace) * 0.1:.1f} s"
    )
    write_gif(episode.images, episode.trace, title, gif)
    interventions = sum(s.intervened for s in episode.trace)
    return Replay(trial, outcome, len(episode.trace), interventions, gif)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("eval_dir", type=Path, help="a `pabal eval` output directory")
    parser.add_argument("--method", required=True, help=f"one of: {', '.join(BY_NAME)}")
    parser.add_argument("--trial", type=int, required=True, help="index in scene order, from 0")
    parser.add_argument("--out", type=Path, default=Path("replay"), help="(default: replay/)")


def run(args: argparse.Namespace) -> int:
    try:
        result = replay(args.eval_dir, args.method, args.trial, args.out)
    except (EvalError, OSError, KeyError, json.JSONDecodeError) as exc:
        print(f"pabal replay: error: {exc}")
        return EXIT_BAD_INPUT
    r = result.recorded
    seconds = result.steps * 0.1
    line = (
        f"{args.method} trial {args.trial} (seed {r.seed}): {result.outcome} at "
        f"{seconds:.1f} s ({result.steps} steps, {result.interventions} interventions)"
    )
    if not result.reproduced:
        print(
            f"{line}; NOT as recorded ({r.outcome} in {r.steps} steps, {r.interventions} "
            f"interventions); wrote {result.animation_gif}"
        )
        return EXIT_FAILED
    print(f"{line}, as recorded; wrote {result.animation_gif}")
    return EXIT_OK
