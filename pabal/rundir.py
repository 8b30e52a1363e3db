"""The run directory: resolved config, metrics, logs and checkpoints of one run.

runs/<name>/config.yaml     the resolved config (what `--resume` reads back)
runs/<name>/metrics.csv     long format: time, env_steps, updates, name, value
runs/<name>/train.log       human-readable log lines
runs/<name>/checkpoints/    atomic checkpoints and latest.json
runs/<name>/tb/             TensorBoard events, when tensorboard is installed
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

from pabal.config import ConfigError, TrainConfig, dump_config, load_config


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
        if not resume and (self.checkpoints / "latest.json").exists():
            raise ConfigError(
                f"run.name: {root} already holds a run; pass --resume or pick another run.name"
            )
        self.started = time.time()
        self._metrics = open(root / "metrics.csv", "a", newline="")  # noqa: SIM115 (held for the run)
        self._csv = csv.writer(self._metrics)
        if self._metrics.tell() == 0:
            self._csv.writerow(["time", "env_steps", "updates", "name", "value"])
        self._log = open(root / "train.log", "a")  # noqa: SIM115 (held for the run)
        self._tb = _tensorboard_writer(root / "tb")

    @staticmethod
    def config_path(root: Path) -> Path:
        return root / "config.yaml"

    def save_config(self, config: TrainConfig) -> None:
        self.config_path(self.root).write_text(dump_config(config))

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
            if self._tb is not None:
                self._tb.add_scalar(name, value, updates)
        self._metrics.flush()

    def log(self, line: str) -> None:
        self._log.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n")
        self._log.flush()

    def close(self) -> None:
        self._metrics.close()
        self._log.close()
        if self._tb is not None:
            self._tb.close()


def _tensorboard_writer(path: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(path))
