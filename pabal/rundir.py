"""The run directory: resolved config, metrics, logs and checkpoints of one run.

runs/<name>/config.yaml     the resolved config (what `--resume` reads back)
runs/<name>/metrics.csv     long format: time, env_steps, updates, name, value
runs/<name>/events.jsonl    what happened (start, evaluations, restarts, stop), one JSON object
                            per line: {"time": unix seconds, "event": kind, **fields}
runs/<name>/train.log       the same events as lines for people (`EVENT_LINES`)
runs/<name>/checkpoints/    atomic checkpoints and latest.json
runs/<name>/replay/         each buffer's transitions (buffer-<i>.pt, verified as checkpoints
                            are; pabal/runtime/replay_store.py), on every node with a buffer
runs/<name>/tb/             TensorBoard events, when tensorboard is installed: each metric by
                            updates, and by env steps under by_env_steps/
"""

from __future__ import annotations

import csv
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pabal.checkpoint import INDEX
from pabal.config import ConfigError, TrainConfig, dump_config, load_config
from pabal.inputs import read_bytes

REPLAY_DIR = "replay"  # each buffer's transitions (pabal/runtime/replay_store.py)

# Every event a run records and its line in train.log; the fields are the placeholders.
EVENT_LINES: dict[str, str] = {
    "start": "start at updates={updates} env_steps={env_steps}",  # single-process mode
    "node_started": "node {node}: started {processes} processes",  # a cluster node
    "eval": "eval at updates={updates}: best {best_of} of {episodes} = {score:.2f}",
    "exited": "{process} exited with {code}; restart in {restart_in_s:.1f}s",
    "restarted": "{process} restarted ({restarts})",
    "hung": "{process} sent no heartbeat for {silent_s:.1f}s; killed",
    "stalled": "stalled: {what} stopped advancing {stalled_s:.0f}s ago while every process "
    "heartbeats; likely {where}; {action}",
    "stall_over": "{what} advancing again",
    "fork_server_exited": "the fork server (pid {pid}) exited; workers start as new interpreters",
    "budget_reached": "budget reached at updates={updates}",
    "interrupted": "interrupted: writing a final checkpoint",
    "cannot_run": "cannot run: {reason}",
    "error": "error: {message}",
    "stop": "stop at updates={updates} env_steps={env_steps}",
    "node_stopped": "node {node}: stopped",
    "standby": (
        "{computing} of {learners} learners compute at once (owner.group_size; {cores} cores "
        "here): the others stand by to replace a lost one"
    ),
    "spares": (
        "{computing} of {learners} learners compute (owner.combine sync: rounds_in_flight "
        "{rounds} x learners_per_round {per_round}); the others are spares that add no speed: "
        "raise owner.learners_per_round, or use owner.combine allreduce (docs/scaling.md)"
    ),
}
# Fields readers count with: whole numbers in every event that has them.
COUNT_FIELDS = frozenset(
    {
        "updates",
        "env_steps",
        "processes",
        "restarts",
        "code",
        "computing",
        "learners",
        "cores",
        "rounds",
        "per_round",
    }
)
SESSION_STARTS = frozenset({"start", "node_started"})
SESSION_ENDS = frozenset({"stop", "node_stopped"})


@dataclass(frozen=True)
class Event:
    """One entry of events.jsonl (`time` is unix seconds, 0 until written)."""

    kind: str
    fields: dict[str, Any] = field(default_factory=dict)
    time: float = 0.0

    def line(self) -> str:
        return EVENT_LINES[self.kind].format(**self.fields)


def _well_formed(event: Event) -> bool:
    try:
        event.line()
    except (KeyError, ValueError, TypeError, IndexError):
        return False
    counts = (event.fields[k] for k in COUNT_FIELDS & event.fields.keys())
    return all(isinstance(v, int) and not isinstance(v, bool) for v in counts)


# TensorBoard: every metric by updates under its own name, and by env steps under this prefix;
# written to disk at least this often, so that a running run can be watched.
BY_ENV_STEPS = "by_env_steps"
TB_FLUSH_S = 10


class RunDir:
    """Creates (or reopens, on resume) a run directory and writes into it."""

    def __init__(self, root: Path, resume: bool) -> None:
        self.root = root
        self.checkpoints = root / "checkpoints"
        try:
            root.mkdir(parents=True, exist_ok=True)
            self.checkpoints.mkdir(exist_ok=True)
            probe = self.checkpoints / ".write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise ConfigError(f"run.dir: cannot write in {root} ({exc.strerror})") from None
        if not resume and holds_checkpoints(root):
            raise ConfigError(
                f"run.name: {root} already holds a run; pass --resume to continue it, --fresh "
                "to start it over, or pick another run.name"
            )
        if not resume:  # a fresh run: transitions a stopped one left here are not its own
            shutil.rmtree(root / REPLAY_DIR, ignore_errors=True)
        self.started = time.time()
        try:  # held open for the run
            self._metrics = open(root / "metrics.csv", "a", newline="")  # noqa: SIM115
            self._log = open(root / "train.log", "a")  # noqa: SIM115
            self._events = open(root / "events.jsonl", "a")  # noqa: SIM115
            self._tb = _tensorboard_writer(root / "tb")
        except OSError as exc:
            raise ConfigError(f"run.dir: cannot write {exc.filename} ({exc.strerror})") from None
        self._csv = csv.writer(self._metrics)
        if self._metrics.tell() == 0:
            self._csv.writerow(["time", "env_steps", "updates", "name", "value"])

    @staticmethod
    def config_path(root: Path) -> Path:
        return root / "config.yaml"

    def save_config(self, config: TrainConfig) -> None:
        path = self.config_path(self.root)
        try:
            path.write_text(dump_config(config))
        except OSError as exc:
            raise ConfigError(f"run.dir: cannot write {path} ({exc.strerror})") from None

    @classmethod
    def load_config(cls, root: Path, overrides: list[str]) -> TrainConfig:
        path = cls.config_path(root)
        if not path.exists():
            raise ConfigError(f"{path}: file not found (nothing to resume)")
        return load_config(path, overrides)

    def write_metrics(self, env_steps: int, updates: int, values: dict[str, float]) -> None:
        now = round(time.time() - self.started, 3)
        for name, value in values.items():
            self._csv.writerow([now, env_steps, updates, name, f"{value:.6g}"])
            if self._tb is not None:  # updates on the x axis, and a second series by env steps
                self._tb.add_scalar(name, value, updates)
                self._tb.add_scalar(f"{BY_ENV_STEPS}/{name}", value, env_steps)
        self._metrics.flush()

    def event(self, kind: str, **fields: Any) -> None:
        """Record an event in events.jsonl and its line in train.log."""
        line = Event(kind, fields).line()  # an unknown kind or a missing field raises here
        now = time.time()
        self._events.write(json.dumps({"time": round(now, 3), "event": kind, **fields}) + "\n")
        self._events.flush()
        self._log.write(f"{time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(now))} {line}\n")
        self._log.flush()

    @staticmethod
    def read_events(root: Path) -> list[Event]:
        """events.jsonl, skipping what a reader cannot trust: a line a killed run left
        unfinished, an unknown kind, or an event without its fields or with counts that are
        not whole numbers (a hand-edited file)."""
        path = root / "events.jsonl"
        if not path.exists():
            return []
        events = []
        for raw in read_bytes(path).decode("utf-8", errors="replace").splitlines():
            try:
                entry = json.loads(raw)
                when, kind = float(entry.pop("time")), str(entry.pop("event"))
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
            if kind in EVENT_LINES and _well_formed(Event(kind, entry, when)):
                events.append(Event(kind, entry, when))
        return events

    def close(self) -> None:
        self._metrics.close()
        self._log.close()
        self._events.close()
        if self._tb is not None:
            self._tb.close()


def holds_checkpoints(root: Path) -> bool:
    """Whether the run directory `root` holds a checkpoint or an index of them (whole or not)."""
    directory = root / "checkpoints"
    return (directory / INDEX).exists() or any(directory.glob("ckpt-*.pt"))


def set_aside(root: Path) -> Path | None:
    """Move an earlier run's directory to `<name>.old-<n>` (the first n free), so that a fresh
    start deletes nothing; None when there was none."""
    if not root.is_dir() or not any(root.iterdir()):
        return None
    n = 1
    while (aside := root.with_name(f"{root.name}.old-{n}")).exists():
        n += 1
    try:
        root.rename(aside)
    except OSError as exc:
        raise ConfigError(f"--fresh: cannot move {root} to {aside} ({exc.strerror})") from None
    return aside


def _tensorboard_writer(path: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(path), flush_secs=TB_FLUSH_S)
