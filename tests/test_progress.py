"""The progress display ends on the run's last word: 100% at the budget and the final
evaluation, off a terminal (plain lines) and on one (rich's bar)."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pabal.config import TrainConfig
from pabal.progress import TrainingProgress
from pabal.testing.configs import tiny_cluster

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def progress(updates: int = 100) -> TrainingProgress:
    cfg = TrainConfig.model_validate({"budget": {"updates": updates}})
    return TrainingProgress(cfg)


def test_off_a_terminal_finish_prints_at_once_where_update_waits(capsys) -> None:
    shown = progress()
    shown.update(10, 40, [-5.0], None)  # the first plain line
    shown.update(10, 99, [-5.0], -3.0)  # within the interval: not shown
    shown.finish(10, 100, [-5.0], -2.5)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2
    assert lines[-1].startswith("[100.0%]") and lines[-1].endswith("eval -2.5")


def single_config(tmp_path: Path, mode: str) -> Path:
    cfg = tiny_cluster("progress", "tcp/127.0.0.1:1", 301, eval={"interval_updates": 200})
    cfg["run"].update(progress=True, dir=str(tmp_path / "runs"))
    if mode == "single":
        cfg["mode"] = "single"
        del cfg["cluster"]
    else:
        from pabal.testing.ports import free_port

        cfg["cluster"] = {"listen": [f"tcp/127.0.0.1:{free_port()}"]}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def final_score(stdout: str) -> str:
    """The final evaluation score the run's stop line names."""
    found = re.search(r"final eval score (-?[0-9.]+)", stdout)
    assert found, stdout
    return f"{float(found.group(1)):.1f}"


@pytest.mark.parametrize("mode", ["single", pytest.param("cluster", marks=pytest.mark.zenoh)])
@pytest.mark.timeout(180)
def test_off_a_terminal_the_last_progress_line_is_the_end(tmp_path: Path, mode: str) -> None:
    argv = [sys.executable, "-m", "pabal.cli.launch", str(single_config(tmp_path, mode))]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=170, check=True)
    last = [line for line in done.stderr.splitlines() if line.startswith("[")][-1]
    assert last.startswith("[100.0%]"), done.stderr
    assert last.endswith(f"eval {final_score(done.stdout)}"), (last, done.stdout)


@pytest.mark.timeout(180)
def test_on_a_terminal_the_bar_ends_at_100_percent_with_the_final_score(tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "pabal.cli.launch", str(single_config(tmp_path, "single"))]
    leader, follower = pty.openpty()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=follower, text=True)
    os.close(follower)
    screen = b""
    while True:
        try:
            chunk = os.read(leader, 65536)
        except OSError:  # the pty closed: the run has exited
            break
        if not chunk:
            break
        screen += chunk
    os.close(leader)
    stdout = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0, stdout
    frames = [ANSI.sub("", f) for f in re.split(r"\r|\n", screen.decode(errors="replace"))]
    last = [f for f in frames if "training" in f][-1]
    assert "100%" in last and f"eval {final_score(stdout)}" in last, (last, stdout)
