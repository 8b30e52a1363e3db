"""`pabal demo`: one shielded or unshielded merge, its snapshots, state plots and trace."""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from PIL import Image

import pabal.env
from pabal.algo.networks import TanhGaussianPolicy
from pabal.experiments import animation, demo
from pabal.experiments.demo import (
    DEFAULT_LAM,
    DEFAULT_POLICY,
    DemoResult,
    StepRecord,
    _env_kwargs,
    add_arguments,
    pick_frames,
    run,
    run_demo,
)
from pabal.experiments.policy_file import read_policy, save_policy
from pabal.experiments.trials import UNSHIELDED
from pabal.shield import (
    ACTION_HIGH,
    ACTION_LOW,
    BicycleParams,
    SafetyShield,
    ShieldResult,
    Status,
    bicycle_step,
)

from . import helpers

pytestmark = pytest.mark.sumo
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return helpers.tiny_policy_file(tmp_path_factory.mktemp("policy") / "random.pt")


@pytest.fixture(scope="module")
def shielded(
    policy_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[DemoResult, list[ShieldResult]]:
    """A sparse shielded episode of the random policy, with every result the shield returned.

    This seed's episode (about 60 steps) has both unchanged and corrected steps."""
    outputs: list[ShieldResult] = []
    correct = SafetyShield.correct

    def spy(self: SafetyShield, world: object, action: np.ndarray) -> ShieldResult:
        outputs.append(correct(self, world, action))
        return outputs[-1]

    out = tmp_path_factory.mktemp("demo")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SafetyShield, "correct", spy)
        result = run_demo(read_policy(policy_path), density="sparse", seed=0, lam=0.5, out_dir=out)
    return result, outputs


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pabal demo")
    add_arguments(parser)
    return parser.parse_args(argv)


def _check_png(path: Path, min_width: int) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert path.stat().st_size > 20_000
    image = matplotlib.image.imread(path)
    assert image.shape[1] >= min_width
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_writes_the_pictures_and_the_trace(shielded: tuple[DemoResult, list[ShieldResult]]):
    result, _ = shielded
    assert result.snapshots_png.name == "demo-sparse-snapshots.png"
    assert result.states_png.name == "demo-sparse-states.png"
    _check_png(result.snapshots_png, 1000)
    _check_png(result.states_png, 800)
    data = json.loads(result.trace_json.read_text())
    summary, trace = data["summary"], data["trace"]
    assert result.trace_json.name == "demo-sparse.json"
    assert len(trace) == summary["steps"] == result.steps == len(result.trace) > 10
    t = np.array([s["t"] for s in trace])
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-9)
    assert summary["sim_time"] == pytest.approx(result.steps * 0.1)
    assert summary["outcome"] == result.outcome != "running"
    assert summary["lam"] == 0.5 and summary["shield"] is True
    assert summary["interventions"] == sum(s["intervened"] for s in trace) == result.interventions
    assert summary["infeasible"] == sum(s["status"] == "infeasible" for s in trace)
    steer = [abs(np.degrees(s["applied"][1])) for s in trace]
    assert summary["max_abs_steer_deg"] == pytest.approx(max(steer))


def test_the_animation_plays_every_step_with_its_actions_and_the_shields_status(
    shielded: tuple[DemoResult, list[ShieldResult]],
):
    result, _ = shielded
    assert result.animation_gif.name == "demo-sparse.gif"
    assert result.animation_gif.stat().st_size < 3_000_000  # small enough to embed
    with Image.open(result.animation_gif) as gif:
        assert gif.n_frames == result.steps and gif.info["duration"] == 100  # real time
        assert gif.width == 960
        frames = []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB"), dtype=np.int16))
    assert all(f.std() > 5 for f in frames)  # not blank
    assert any(np.abs(a - b).sum() > 0 for a, b in itertools.pairwise(frames))  # it moves
    # Captions in red exactly on the shield's interventions.
    caption = [f[-12:, :, :] for f in frames]
    red = [
        bool(((c[..., 0] - c[..., 1] > 40) & (c[..., 0] - c[..., 2] > 40)).any()) for c in caption
    ]
    assert red == [s.intervened for s in result.trace]


def test_the_mp4_has_the_gifs_frames_in_real_time(
    shielded: tuple[DemoResult, list[ShieldResult]],
):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    result, _ = shielded
    mp4 = result.animation_gif.with_suffix(".mp4")
    assert mp4 in result.files and mp4.stat().st_size < 3_000_000
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    assert meta["fps"] == 10 and meta["size"][0] == 960 and meta["codec"] == "h264"
    frames = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], 960, 3) for f in reader]
    assert len(frames) == result.steps
    with Image.open(result.animation_gif) as gif:
        gif.seek(result.steps // 2)
        middle = np.asarray(gif.convert("RGB"), dtype=np.int16)
    video = frames[result.steps // 2][: middle.shape[0]].astype(np.int16)
    assert np.abs(video - middle).mean() < 12  # the same picture, up to compression


def test_without_ffmpeg_only_the_gif_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(animation, "find_ffmpeg", lambda: None)
    image = np.full((40, 60, 3), 200, np.uint8)
    steps = [
        StepRecord(0.1 * i, 0, 0, 0, 10.0, (0.0, 0.0), (0.0, 0.0), "unchanged") for i in range(3)
    ]
    written = animation.write_animations([image] * 3, steps, "t", tmp_path / "a.gif")
    assert written == (tmp_path / "a.gif",) and not (tmp_path / "a.mp4").exists()


def test_captions_name_the_actions_and_the_shield():
    step = StepRecord(1.5, 0.0, 0.0, 0.0, 12.25, (1.0, 0.05), (0.5, -0.05), "corrected")
    text = animation.caption(step)
    assert "t  1.5 s" in text and "v 12.2 m/s" in text and "shield: corrected" in text
    assert "proposed a +1.0 m/s², δ  +2.9°" in text and "applied a +0.5 m/s², δ  -2.9°" in text


def test_smoothness_figures_count_sign_flips_reversals_and_the_largest_wheel_angle():
    def step(accel, steer):
        return StepRecord(0.0, 0.0, 0.0, 0.0, 10.0, (accel, steer), (accel, steer), "unshielded")

    trace = tuple(
        step(a, d) for a, d in [(1.0, 0.1), (-1.0, -0.2), (0.01, 0.0), (-0.5, 0.0), (2.0, 0.0)]
    )
    paths = (Path(), Path(), Path(), Path())
    result = DemoResult("sparse", 0, None, (), "success", 0.5, 5, 0, 0, (0, 0, 0, 0), *paths, trace)
    assert result.accel_sign_flips == 2  # +, -, (0.01 ignored), -, +
    assert result.max_abs_steer_deg == pytest.approx(np.degrees(0.2))
    # the wheel from straight ahead: +0.1, -0.3, +0.2, 0, 0
    assert result.mean_abs_steer_change_deg == pytest.approx(np.degrees(0.6 / 5))
    assert result.steer_reversals == 2


def test_applied_action_is_the_shields_output(shielded: tuple[DemoResult, list[ShieldResult]]):
    result, outputs = shielded
    assert len(outputs) == result.steps
    for step, out in zip(result.trace, outputs, strict=True):
        assert step.applied == tuple(out.action.tolist())
        assert step.status == out.status.value
    applied = np.array([s.applied for s in result.trace])
    assert np.all(applied >= ACTION_LOW) and np.all(applied <= ACTION_HIGH)  # the env's clip box
    changed = [s for s in result.trace if s.intervened]
    assert 0 < result.interventions == len(changed) < result.steps
    assert all(s.applied != s.proposed for s in changed)
    assert all(s.applied == s.proposed for s in result.trace if s.status == Status.UNCHANGED.value)


def test_the_env_drove_the_recorded_actions(shielded: tuple[DemoResult, list[ShieldResult]]):
    """Each recorded state follows from the previous one and its applied action."""
    result, _ = shielded
    states = [np.array([s.x, s.y, s.heading, s.speed]) for s in result.trace]
    states.append(np.array(result.final_state))
    for k, step in enumerate(result.trace):
        predicted = bicycle_step(states[k], np.array(step.applied), BicycleParams())
        np.testing.assert_allclose(predicted, states[k + 1], atol=1e-9)


def test_a_policy_commanding_wheel_turns_is_shielded_and_recorded_in_wheel_angles(tmp_path):
    """Trained with steer_command "rate": the demo's env takes turns, the shield and the trace
    see wheel angles, each within a step of the limit (0.04 rad) of the last, as the env
    applied them."""
    limit = {"density": "medium", "steer_rate": 0.4, "steer_command": "rate"}
    path = helpers.tiny_policy_file(tmp_path / "rate.pt", 3, limit)
    result = run_demo(read_policy(path), density="dense", seed=0, lam=0.5, out_dir=tmp_path)
    angles = [0.0, *(s.applied[1] for s in result.trace)]
    assert max(abs(b - a) for a, b in itertools.pairwise(angles)) <= 0.04 + 1e-9
    for before, step in zip(angles, result.trace, strict=False):
        assert abs(step.proposed[1] - before) <= 0.04 + 1e-6  # a turn's angle is in reach
    states = [np.array([s.x, s.y, s.heading, s.speed]) for s in result.trace]
    states.append(np.array(result.final_state))
    for k, step in enumerate(result.trace):
        predicted = bicycle_step(states[k], np.array(step.applied), BicycleParams())
        np.testing.assert_allclose(predicted, states[k + 1], atol=1e-6)
    summary = json.loads((tmp_path / "demo-dense.json").read_text())["summary"]
    assert summary["steer_reversals"] == result.steer_reversals
    assert summary["mean_abs_steer_change_deg"] <= np.degrees(0.04)


def test_no_shield_records_no_interventions(policy_path: Path, tmp_path: Path):
    result = run_demo(read_policy(policy_path), density="dense", seed=1, lam=None, out_dir=tmp_path)
    assert result.interventions == result.infeasible == 0
    assert {s.status for s in result.trace} == {UNSHIELDED}
    for step in result.trace:
        assert step.applied == tuple(np.clip(step.proposed, ACTION_LOW, ACTION_HIGH).tolist())
    summary = json.loads((tmp_path / "demo-dense.json").read_text())["summary"]
    assert summary["shield"] is False and summary["lam"] is None
    assert summary["interventions"] == 0
    _check_png(tmp_path / "demo-dense-snapshots.png", 1000)
    _check_png(tmp_path / "demo-dense-states.png", 800)


def test_cli_runs_and_prints_one_summary_line(
    policy_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    out = tmp_path / "demo"
    args = _parse(["--policy", str(policy_path), "--density", "sparse", "--no-shield"])
    args.out = out
    assert run(args) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == 1
    assert "no shield" in printed[0] and str(out / "demo-sparse.json") in printed[0]
    assert sorted(p.name for p in out.iterdir()) == [
        "demo-sparse-snapshots.png",
        "demo-sparse-states.png",
        "demo-sparse.gif",
        "demo-sparse.json",
        *(["demo-sparse.mp4"] if animation.find_ffmpeg() else []),
    ]


@pytest.mark.parametrize("content", [None, b"not a policy", "wrong_obs_dim"])
def test_cli_rejects_a_bad_policy_file_in_one_line(
    content: bytes | str | None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    path = tmp_path / "policy.pt"
    if content == "wrong_obs_dim":
        policy = TanhGaussianPolicy(
            3, helpers.LOW, helpers.HIGH, layers=1, units=8, activation="gelu"
        )
        save_policy(path, policy, {"run": "pendulum"})
    elif content is not None:
        path.write_bytes(content)
    args = _parse(["--policy", str(path), "--density", "sparse"])
    args.out = tmp_path / "demo"
    assert run(args) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pabal demo: error: ")
    assert str(path) in err[0]
    assert captured.out == ""
    assert not args.out.exists()


def test_cli_reports_a_sumo_failure_in_one_line(
    policy_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
):
    def fail(*args: object, **kwargs: object) -> None:
        raise pabal.env.SumoError("SUMO failed during step 3: boom")

    monkeypatch.setattr(demo, "run_demo", fail)
    assert run(_parse(["--policy", str(policy_path), "--density", "dense"])) == 1
    assert capsys.readouterr().err == "pabal demo: error: SUMO failed during step 3: boom\n"


def test_cli_defaults():
    args = _parse(["--density", "dense"])
    assert args.policy == DEFAULT_POLICY == Path("policies/dsac-safe.pt")
    assert (args.seed, args.lam, args.no_shield, args.out) == (0, DEFAULT_LAM, False, Path("demo"))
    assert _parse(["--density", "sparse", "--lam", "1"]).lam == 1.0


@pytest.mark.parametrize(
    "argv",
    [
        ["--density", "sparse", "--lam", "0"],
        ["--density", "sparse", "--lam", "1.5"],
        ["--density", "sparse", "--lam", "-0.5"],
        ["--density", "sparse", "--lam", "nan"],
        ["--density", "sparse", "--lam", "half"],
        ["--density", "foo"],
        ["--density", "medium"],
        [],
        ["--density", "sparse", "--lam", "0.9", "--no-shield"],
    ],
)
def test_argparse_rejects(argv: list[str], capsys: pytest.CaptureFixture[str]):
    with pytest.raises(SystemExit) as exc:
        _parse(argv)
    assert exc.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_pick_frames_spreads_over_the_episode():
    frames = [(float(t), np.zeros((1, 1, 3))) for t in range(13)]
    assert [t for t, _ in pick_frames(frames, 6)] == [0.0, 2.0, 5.0, 7.0, 10.0, 12.0]
    short = [(0.0, np.zeros((1, 1, 3))), (0.6, np.ones((1, 1, 3)))]
    assert [t for t, _ in pick_frames(short, 6)] == [0.0, 0.6]


def test_env_as_trained_at_the_demos_density():
    trained = {
        "env": pabal.env.ENV_ID,
        "env_kwargs": {"density": "medium", "lane_rates": [0.1] * 3, "lateral_resolution": None},
    }
    assert _env_kwargs(trained, "dense") == {
        "lateral_resolution": None,
        "density": "dense",
        "render_mode": "rgb_array",
    }
    other = {"env": "Pendulum-v1", "env_kwargs": {"g": 9.81}}
    assert _env_kwargs(other, "sparse") == {"density": "sparse", "render_mode": "rgb_array"}
    assert _env_kwargs({}, "sparse") == {"density": "sparse", "render_mode": "rgb_array"}


def test_a_failing_ffmpeg_costs_the_mp4_not_the_gif(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(animation, "find_ffmpeg", lambda: str(tmp_path / "no-such-ffmpeg"))
    image = np.full((40, 60, 3), 200, np.uint8)
    steps = [
        StepRecord(0.1 * i, 0, 0, 0, 10.0, (0.0, 0.0), (0.0, 0.0), "unchanged") for i in range(3)
    ]
    written = animation.write_animations([image] * 3, steps, "t", tmp_path / "a.gif")
    assert written == (tmp_path / "a.gif",) and (tmp_path / "a.gif").stat().st_size > 0
    assert "warning: no MP4" in capsys.readouterr().err
