"""`--gui`: the demo and a replayed trial in sumo-gui on a virtual display (Xvfb), the same
episode as without it, a screenshot that shows the scene, and one line when there is no display."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pabal.cli.pabal import main
from pabal.env.render import EGO_COLOR
from pabal.experiments.evaluate import TrialLog, make_settings, run_trials

from .helpers import tiny_policy_file

pytestmark = [pytest.mark.sumo, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def display():
    """A virtual X display of its own for this module."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb)")
    number = next(n for n in range(90, 200) if not Path(f"/tmp/.X{n}-lock").exists())
    server = subprocess.Popen(
        [xvfb, f":{number}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    socket = Path(f"/tmp/.X11-unix/X{number}")
    deadline = time.monotonic() + 20
    while not socket.exists() and server.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert socket.exists(), "Xvfb did not start"
    yield f":{number}"
    server.terminate()
    server.wait(timeout=10)


def assert_shows_the_ego(path: Path) -> None:
    """Not a blank window: the view follows the ego, drawn in the env's ego colour."""
    with Image.open(path) as image:
        pixels = np.asarray(image.convert("RGB")).reshape(-1, 3).astype(int)
    assert len(pixels) >= 640 * 400
    ego = np.round(255 * np.array(EGO_COLOR))
    assert (np.abs(pixels - ego).max(axis=1) <= 30).sum() >= 100
    _, counts = np.unique(pixels, axis=0, return_counts=True)
    assert counts.max() < 0.9 * len(pixels)


def summary(out_dir: Path, density: str) -> dict:
    return json.loads((out_dir / f"demo-{density}.json").read_text())["summary"]


def test_demo_in_sumo_gui_is_the_animated_episode(display, tmp_path, monkeypatch, capsys):
    policy = tiny_policy_file(tmp_path / "p.pt")
    args = ["demo", "--policy", str(policy), "--density", "sparse", "--seed", "2"]
    assert main([*args, "--out", str(tmp_path / "demo")]) == 0
    drawn = summary(tmp_path / "demo", "sparse")
    capsys.readouterr()
    monkeypatch.setenv("DISPLAY", display)
    shot = tmp_path / "gui.png"
    assert main([*args, "--gui", "--screenshot", str(shot)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("sparse, seed 2, shield lambda=0.5, look-ahead 0.3 s: ")
    assert f"{drawn['outcome']} at {drawn['sim_time']:.1f} s ({drawn['steps']} steps" in line
    assert line.endswith(f"in sumo-gui; wrote {shot}")
    assert_shows_the_ego(shot)


def test_replay_in_sumo_gui_ends_as_recorded(display, tmp_path, monkeypatch, capsys):
    policy = tiny_policy_file(tmp_path / "p.pt")
    settings = make_settings(["gap-acceptance"], "sparse", 5, {"safe": policy, "nosafe": policy})
    run_trials(settings, 1, 1, TrialLog(tmp_path / "eval", settings))
    monkeypatch.setenv("DISPLAY", display)
    shot = tmp_path / "replay.png"
    argv = ["replay", str(tmp_path / "eval"), "--method", "gap-acceptance", "--trial", "0"]
    assert main([*argv, "--gui", "--screenshot", str(shot)]) == 0
    assert "as recorded" in capsys.readouterr().out
    assert_shows_the_ego(shot)


def test_without_a_display_gui_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    policy = tiny_policy_file(tmp_path / "p.pt")
    code = main(["demo", "--policy", str(policy), "--density", "sparse", "--gui"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "\n" not in err and "needs a display ($DISPLAY)" in err


def test_screenshot_without_gui_is_refused(tmp_path, capsys):
    policy = tiny_policy_file(tmp_path / "p.pt")
    code = main(["demo", "--policy", str(policy), "--density", "sparse", "--screenshot", "x.png"])
    assert code == 2 and "--screenshot needs --gui" in capsys.readouterr().err
