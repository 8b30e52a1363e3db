"""`pabal eval`: Table 3 by many trials per method, spread over the machine's cores.

Trial i of every method runs the scene `env.reset(seed=seed + i)`, so methods meet the same
traffic. Each worker process holds one libsumo env (one simulation per process), the policies
and the shields. Every finished trial is appended to `trials.jsonl` at once: an interrupted
evaluation loses nothing, and the same command continues it (with more `--trials`, too).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from pabal.bundled import find_policy
from pabal.experiments.methods import BY_NAME, METHODS, Method
from pabal.experiments.stats import MethodSummary, summarize_method
from pabal.experiments.table import markdown_table
from pabal.experiments.trials import TrialResult
from pabal.inputs import InputError, read_bytes, read_text
from pabal.monitor.view import duration

TRIALS_FILE, SETTINGS_FILE = "trials.jsonl", "settings.json"
RESULTS_FILE, TABLE_FILE = "results.json", "table.md"
# Env kwargs that change what a driver can do, taken from the policies' training: the trials
# run every method (the rule too) in that env. Traffic and reward settings are the trials' own.
DRIVER_KWARGS = ("steer_rate", "steer_command")


class EvalError(InputError):
    """Bad settings or an output directory that belongs to another evaluation; one line."""


@dataclass(frozen=True)
class EvalSettings:
    """What defines the trials (saved with them; a continued evaluation must match)."""

    methods: tuple[str, ...]
    density: str
    seed: int
    policies: dict[str, str]  # variant ("safe", "nosafe") -> path
    policy_sha256: dict[str, str]
    definitions: dict[str, dict[str, Any]]  # method -> how it drives (policy, lam, lookahead)
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # DRIVER_KWARGS the policies share

    def comparable(self) -> dict[str, Any]:
        return {"density": self.density, "seed": self.seed, "env_kwargs": self.env_kwargs}


def make_settings(
    methods: list[str], density: str, seed: int, policies: dict[str, Path]
) -> EvalSettings:
    unknown = [m for m in methods if m not in BY_NAME]
    if unknown:
        raise EvalError(f"unknown method {unknown[0]!r}; choose from {', '.join(BY_NAME)}")
    variants = sorted({p for m in methods if (p := BY_NAME[m].policy) is not None})
    try:  # a path that exists, or a bundled policy by name
        policies = {v: find_policy(policies[v]) for v in variants}
    except InputError as exc:
        raise EvalError(str(exc)) from None
    return EvalSettings(
        methods=tuple(methods),
        density=density,
        seed=seed,
        policies={v: str(policies[v]) for v in variants},
        policy_sha256={v: _sha256(policies[v]) for v in variants},
        definitions={m: method_definition(BY_NAME[m]) for m in methods},
        env_kwargs=driver_kwargs({v: policies[v] for v in variants}),
    )


def driver_kwargs(policies: dict[str, Path]) -> dict[str, Any]:
    """The `DRIVER_KWARGS` the policies were trained with; they must agree."""
    from pabal.experiments.policy_file import read_policy

    found: dict[str, tuple[str, Any]] = {}
    for variant, path in policies.items():
        trained = read_policy(path).trained.get("env_kwargs") or {}
        for key in DRIVER_KWARGS:
            value = trained.get(key)
            if key in found and found[key][1] != value:
                other, theirs = found[key]
                raise EvalError(
                    f"the {other} policy was trained with {key}={theirs!r}, the {variant} "
                    f"policy with {value!r}: the trials need one env for both"
                )
            found[key] = (variant, value)
    return {k: v for k, (_, v) in found.items() if v is not None}


def method_definition(method: Method) -> dict[str, Any]:
    """How `method` drives, as saved with its trials."""
    return {"policy": method.policy, "lam": method.lam, "lookahead": list(method.lookahead)}


def _sha256(path: Path) -> str:
    return hashlib.sha256(read_bytes(path)).hexdigest()


# --- the worker side ---------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(settings: EvalSettings) -> None:
    """Build the env, the policies and the drivers once per process."""
    import gymnasium as gym
    import torch

    import pabal.env  # noqa: F401 (registers pabal/OnRampMerge-v0)
    from pabal.experiments.policy_file import read_policy

    torch.set_num_threads(1)
    env = gym.make("pabal/OnRampMerge-v0", density=settings.density, **settings.env_kwargs)
    policies = {v: read_policy(p) for v, p in settings.policies.items()}
    drivers = {name: method_driver(BY_NAME[name], env, policies) for name in settings.methods}
    _WORKER.update(env=env, drivers=drivers)


def method_driver(method: Method, env: Any, policies: dict[str, Any]) -> Any:
    """How `method` drives in `env`: the rule, or a policy with or without the shield."""
    from pabal.experiments.gap_acceptance import GapAcceptanceController
    from pabal.experiments.trials import BaselineDriver, PolicyDriver
    from pabal.shield import SafetyShield

    if method.policy is None:
        return BaselineDriver(GapAcceptanceController(env.unwrapped.geometry))
    if method.lam is None:
        shield = None
    else:
        shield = SafetyShield(lam=method.lam, footprint=True, lookahead=method.lookahead)
    return PolicyDriver(policies[method.policy], shield, env.unwrapped.controls)


def _run_task(task: tuple[str, int]) -> dict[str, Any]:
    from pabal.experiments.trials import run_trial

    method, seed = task
    return run_trial(_WORKER["env"], _WORKER["drivers"][method], method, seed).to_dict()


# --- the coordinating side ---------------------------------------------------------------------


class TrialLog:
    """`trials.jsonl` plus `settings.json` in one output directory."""

    def __init__(self, out: Path, settings: EvalSettings) -> None:
        self.out = out
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise EvalError(f"{out}: cannot hold the trials ({exc.strerror})") from None
        saved = out / SETTINGS_FILE
        if saved.exists():
            previous = read_settings(saved)
            # Settings saved before env_kwargs were recorded ran the default env.
            previous.setdefault("env_kwargs", {})
            for key, value in settings.comparable().items():
                if previous.get(key) != value:
                    raise EvalError(
                        f"{out}: holds trials with another {key} ({previous.get(key)!r}); "
                        "use another --out"
                    )
            settings = _same_definitions(out, previous, settings)
        saved.write_text(json.dumps(asdict(settings), indent=2) + "\n")
        self.results = self.read_trials(out / TRIALS_FILE)

    @staticmethod
    def read_trials(path: Path) -> list[TrialResult]:
        """The logged trials. A last line without its newline is the trial a killed evaluation
        was writing: it is cut off (and will run again); any other bad line is an error."""
        if not path.exists():
            return []
        text = read_text(path)
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
            path.write_text(text)
        results = []
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                results.append(TrialResult(**json.loads(line)))
            except (ValueError, TypeError):
                raise EvalError(f"{path}:{n}: not a trial record; use another --out") from None
        return results

    def done(self) -> set[tuple[str, int]]:
        return {(r.method, r.seed) for r in self.results}

    def append(self, result: dict[str, Any]) -> None:
        with open(self.out / TRIALS_FILE, "a") as f:
            f.write(json.dumps(result) + "\n")
        self.results.append(TrialResult(**result))


def _same_definitions(out: Path, previous: dict[str, Any], settings: EvalSettings) -> EvalSettings:
    """Refuse to continue trials of a method that now drives differently or of a policy file
    that changed; keep what was saved of the methods and policies this run does not use."""
    saved = previous.get("definitions")
    if not isinstance(saved, dict):
        raise EvalError(
            f"{out}: written by an earlier pabal eval that did not record how each method "
            "drives; use another --out"
        )
    for name, definition in settings.definitions.items():
        if name in saved and saved[name] != definition:
            raise EvalError(
                f"{out}: holds trials of {name} driven as {saved[name]}, now {definition}; "
                "use another --out"
            )
    digests = previous.get("policy_sha256") or {}
    for variant, digest in settings.policy_sha256.items():
        if variant in digests and digests[variant] != digest:
            raise EvalError(
                f"{out}: holds trials of another {variant} policy (SHA-256 {digests[variant]}); "
                "use another --out"
            )
    return replace(
        settings,
        definitions={**saved, **settings.definitions},
        policies={**(previous.get("policies") or {}), **settings.policies},
        policy_sha256={**digests, **settings.policy_sha256},
    )


def read_settings(path: Path) -> dict[str, Any]:
    """An evaluation's settings.json as a mapping (what is in it is checked where it is used)."""
    try:
        data = json.loads(read_text(path))
    except ValueError:
        data = None
    if not isinstance(data, dict):
        raise EvalError(f"{path}: not an evaluation's settings")
    return data


def pending_tasks(settings: EvalSettings, trials: int, done: set[tuple[str, int]]) -> list:
    """Scene-major order: a stopped evaluation has covered every method about equally."""
    seeds = range(settings.seed, settings.seed + trials)
    return [(m, s) for s in seeds for m in settings.methods if (m, s) not in done]


def run_trials(
    settings: EvalSettings, trials: int, workers: int, log: TrialLog, progress: Any = None
) -> None:
    """Run what `log` lacks, appending each result as it arrives."""
    tasks = pending_tasks(settings, trials, log.done())
    if not tasks:
        return
    if workers == 1:
        _init_worker(settings)
        results: Iterator[dict[str, Any]] = map(_run_task, tasks)
        _collect(results, log, progress)
        _WORKER["env"].close()
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(settings,)) as pool:
        _collect(pool.imap_unordered(_run_task, tasks, chunksize=2), log, progress)


def _collect(results: Iterator[dict[str, Any]], log: TrialLog, progress: Any) -> None:
    for result in results:
        log.append(result)
        if progress is not None:
            progress()


def summaries(settings: EvalSettings, log: TrialLog, trials: int) -> list[MethodSummary]:
    """One summary per method over its first `trials` scenes."""
    last = settings.seed + trials
    by_method: dict[str, list[TrialResult]] = {m: [] for m in settings.methods}
    for r in log.results:
        if r.method in by_method and settings.seed <= r.seed < last:
            by_method[r.method].append(r)
    return [summarize_method(m, sorted(rs, key=lambda r: r.seed)) for m, rs in by_method.items()]


def run_timing(trials: int, seconds: float, workers: int) -> dict[str, float]:
    """What this invocation ran, and how fast (a continued evaluation times its own part)."""
    return {
        "trials": trials,
        "seconds": round(seconds, 1),
        "workers": workers,
        "trials_per_s": trials / seconds if seconds > 0 else 0.0,
    }


def write_report(
    out: Path, settings: EvalSettings, table: list[MethodSummary], timing: dict[str, float]
) -> str:
    """results.json and table.md; returns the markdown."""
    from pabal.experiments.methods import PAPER_TABLE_3

    md = markdown_table(table)
    (out / TABLE_FILE).write_text(md)
    report = {
        "settings": asdict(settings),
        "methods": [s.to_dict() for s in table],
        "paper": {m: asdict(r) for m, r in PAPER_TABLE_3.items()},
        "last_run": timing,
    }
    (out / RESULTS_FILE).write_text(json.dumps(report, indent=2) + "\n")
    return md


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)))


ALL_METHODS = [m.name for m in METHODS]


# --- the command line --------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--methods",
        default="all",
        help=f"comma-separated subset of: {', '.join(ALL_METHODS)} (default: all)",
    )
    parser.add_argument(
        "--trials", type=_positive, default=10_000, help="trials per method (default 10000)"
    )
    parser.add_argument(
        "--workers",
        type=_positive,
        default=default_workers(),
        help="worker processes, one libsumo each (default: one per core)",
    )
    parser.add_argument(
        "--density",
        choices=("sparse", "medium", "dense"),
        default="medium",
        help="traffic (default: %(default)s)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="scene seed of the first trial (default: 0)"
    )
    parser.add_argument(
        "--policy-safe",
        type=Path,
        default=Path("policies/dsac-safe.pt"),
        help="policy trained with r_safe (SDSAC, DSAC with safety evaluation; %(default)s)",
    )
    parser.add_argument(
        "--policy-nosafe",
        type=Path,
        default=Path("policies/dsac-nosafe.pt"),
        help="policy trained without r_safe (default: %(default)s)",
    )
    parser.add_argument(
        "--out", type=Path, default=Path("eval"), help="output directory (default: %(default)s)"
    )


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def run(args: argparse.Namespace) -> int:
    methods = ALL_METHODS if args.methods == "all" else [m for m in args.methods.split(",") if m]
    policies = {"safe": args.policy_safe, "nosafe": args.policy_nosafe}
    try:
        settings = make_settings(methods, args.density, args.seed, policies)
        log = TrialLog(args.out, settings)
    except EvalError as exc:
        print(f"pabal eval: error: {exc}", file=sys.stderr)
        return 2
    total = args.trials * len(methods)
    done = len(pending_tasks(settings, args.trials, set())) - len(
        pending_tasks(settings, args.trials, log.done())
    )
    interrupted = False
    started = time.monotonic()
    with EvalProgress(total, done) as progress:
        try:
            run_trials(settings, args.trials, args.workers, log, progress.advance)
        except KeyboardInterrupt:
            interrupted = True
    timing = run_timing(progress.done - done, time.monotonic() - started, args.workers)
    md = write_report(args.out, settings, summaries(settings, log, args.trials), timing)
    print(md)
    if timing["trials"]:
        print(
            f"{timing['trials']} trials in {timing['seconds']:.0f} s on {args.workers} workers "
            f"({timing['trials_per_s']:.1f}/s)"
        )
    print(f"wrote {args.out / TABLE_FILE}, {args.out / RESULTS_FILE}, {args.out / TRIALS_FILE}")
    if interrupted:
        print("interrupted: the same command continues where this one stopped", file=sys.stderr)
        return 130
    return 0


class EvalProgress:
    """A rich bar on a terminal; a plain line every 30 s otherwise; both with this invocation's
    trials per second and the time the rest will take at that rate."""

    def __init__(self, total: int, done: int) -> None:
        self.total, self.done = total, done
        self.console = Console(stderr=True)
        self._bar = Progress(
            TextColumn("[bold]trials"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=self.console,
            disable=not self.console.is_terminal,
        )
        self._task = self._bar.add_task("trials", total=total, completed=done, rate="")
        self._start, self._start_done = time.monotonic(), done
        self._last = self._start

    def __enter__(self) -> EvalProgress:
        self._bar.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._bar.__exit__(None, None, None)

    def rate(self) -> float:
        """Trials per second since this invocation started."""
        elapsed = time.monotonic() - self._start
        return (self.done - self._start_done) / elapsed if elapsed > 0 else 0.0

    def status(self) -> str:
        rate = self.rate()
        left = (self.total - self.done) / rate if rate > 0 else None
        return f"{rate:.1f}/s, {duration(left)} left"

    def advance(self) -> None:
        self.done += 1
        self._bar.update(self._task, completed=self.done, rate=f"{self.rate():.1f}/s")
        if not self.console.is_terminal and time.monotonic() - self._last >= 30.0:
            self._last = time.monotonic()
            print(f"trials {self.done}/{self.total}, {self.status()}", file=sys.stderr, flush=True)
