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
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

import pabal.env
from pabal.env import SumoError
from pabal.experiments.animation import write_animations
from pabal.experiments.demo import add_gui_arguments, drive
from pabal.experiments.evaluate import (
    SETTINGS_FILE,
    TRIALS_FILE,
    EvalError,
    TrialLog,
    method_definition,
    method_driver,
    read_settings,
)
from pabal.experiments.methods import BY_NAME
from pabal.experiments.policy_file import read_policy
from pabal.experiments.trials import TrialResult
from pabal.inputs import InputError, read_bytes

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


@dataclass(frozen=True)
class Replay:
    recorded: TrialResult
    outcome: str
    steps: int
    interventions: int
    animations: tuple[Path, ...]  # the GIF, and the MP4 where ffmpeg is found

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
    if not path.exists():
        raise EvalError(f"{path}: not found (is {eval_dir} a `pabal eval` output directory?)")
    trials = sorted((t for t in TrialLog.read_trials(path) if t.method == method), key=_seed)
    if not 0 <= index < len(trials):
        raise EvalError(f"{method} has {len(trials)} trials in {path}; --trial {index} is not one")
    return trials[index]


def _seed(trial: TrialResult) -> int:
    return trial.seed


@dataclass(frozen=True)
class Recorded:
    """A trial and what is needed to drive it again."""

    trial: TrialResult
    density: str
    policies: dict[str, Any]

    def driver(self, method: str, env: gym.Env) -> Any:
        return method_driver(BY_NAME[method], env, self.policies)


def load(eval_dir: Path, method: str, index: int) -> Recorded:
    """The trial, refused if its method now drives differently or a policy file changed."""
    trial = find_trial(eval_dir, method, index)
    path = eval_dir / SETTINGS_FILE
    settings = read_settings(path)
    recorded = _field(settings, "definitions", dict, path).get(method)
    if recorded != method_definition(BY_NAME[method]):
        raise EvalError(
            f"{eval_dir}: {method} was evaluated as {recorded}, it now drives as "
            f"{method_definition(BY_NAME[method])}; it cannot be replayed"
        )
    digests = _field(settings, "policy_sha256", dict, path)
    policies = {}
    for variant, policy in _field(settings, "policies", dict, path).items():
        digest = hashlib.sha256(read_bytes(Path(policy))).hexdigest()
        if digest != digests.get(variant):
            raise EvalError(f"{policy}: changed since the evaluation; it cannot be replayed")
        policies[variant] = read_policy(Path(policy))
    return Recorded(trial, _field(settings, "density", str, path), policies)


def _field(settings: dict[str, Any], key: str, kind: type, path: Path) -> Any:
    value = settings.get(key)
    if not isinstance(value, kind):
        raise EvalError(f"{path}: not an evaluation's settings (no {key})")
    return value


def replay(eval_dir: Path, method: str, index: int, out_dir: Path) -> Replay:
    rec = load(eval_dir, method, index)
    env = gym.make(pabal.env.ENV_ID, density=rec.density, render_mode="rgb_array")
    try:
        episode = drive(env, rec.driver(method, env), rec.trial.seed)
    finally:
        env.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    gif = out_dir / f"{method}-{index}.gif"
    outcome = episode.info["outcome"]
    title = (
        f"{BY_NAME[method].label}, trial {index} (seed {rec.trial.seed}, {rec.density}): "
        f"{outcome} at t = {len(episode.trace) * 0.1:.1f} s"
    )
    images = cast(list[np.ndarray], episode.images)  # rendered as "rgb_array": all images
    files = write_animations(images, episode.trace, title, gif)
    interventions = sum(s.intervened for s in episode.trace)
    return Replay(rec.trial, outcome, len(episode.trace), interventions, files)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("eval_dir", type=Path, help="a `pabal eval` output directory")
    parser.add_argument("--method", required=True, help=f"one of: {', '.join(BY_NAME)}")
    parser.add_argument("--trial", type=int, required=True, help="index in scene order, from 0")
    parser.add_argument("--out", type=Path, default=Path("replay"), help="(default: replay/)")
    add_gui_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.screenshot and not args.gui:
        print("pabal replay: error: --screenshot needs --gui", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if args.gui:
            return _run_gui(args)
        result = replay(args.eval_dir, args.method, args.trial, args.out)
    except InputError as exc:
        print(f"pabal replay: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SumoError as exc:
        print(f"pabal replay: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    r = result.recorded
    seconds = result.steps * 0.1
    line = (
        f"{args.method} trial {args.trial} (seed {r.seed}): {result.outcome} at "
        f"{seconds:.1f} s ({result.steps} steps, {result.interventions} interventions)"
    )
    if not result.reproduced:
        print(
            f"{line}; NOT as recorded ({r.outcome} in {r.steps} steps, {r.interventions} "
            f"interventions); wrote {_names(result.animations)}"
        )
        return EXIT_FAILED
    print(f"{line}, as recorded; wrote {_names(result.animations)}")
    return EXIT_OK


def _names(paths: tuple[Path, ...]) -> str:
    return ", ".join(map(str, paths))


def _run_gui(args: argparse.Namespace) -> int:
    from pabal.experiments.gui import watch

    rec = load(args.eval_dir, args.method, args.trial)
    watched = watch(
        {"density": rec.density},
        lambda env: rec.driver(args.method, env),
        rec.trial.seed,
        args.screenshot,
    )
    r = rec.trial
    same = (watched.outcome, watched.steps) == (r.outcome, r.steps)
    verdict = "as recorded" if same else f"NOT as recorded ({r.outcome} in {r.steps} steps)"
    print(f"{args.method} trial {args.trial} (seed {r.seed}): {watched.describe()}, {verdict}")
    return EXIT_OK if same else EXIT_FAILED
