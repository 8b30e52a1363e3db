"""Demonstrations of a trained policy (the paper's Figs. 6 to 9): one merge, shown as it drives.

`run_demo` drives one seeded episode of `pabal/OnRampMerge-v0` with the policy's mean action,
corrected by the safety shield (SDSAC, Algorithm 1's online application) unless `lam` is None,
and writes to `out_dir`:

* `demo-<density>-snapshots.png`: top-down frames of the whole road at evenly spaced times;
* `demo-<density>-states.png`: velocity, heading angle, acceleration and front wheel angle
  against time, with the policy's proposed action next to the applied one, shaded where the
  shield intervened;
* `demo-<density>.gif`: the episode in real time, each frame captioned with the proposed and
  applied actions and the shield's status (red while it intervenes);
* `demo-<density>.json`: the summary and the per-step trace.

`add_arguments` and `run` make it an argparse subcommand (`pabal demo`).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

import pabal.env
from pabal.env import SumoError
from pabal.env.merge_env import base_env
from pabal.env.render import EGO_COLOR
from pabal.experiments.animation import write_animations
from pabal.experiments.methods import SHIELD_LOOKAHEAD
from pabal.experiments.policy_file import PolicyFile, PolicyFileError, read_policy
from pabal.experiments.trials import Driver, PolicyDriver
from pabal.inputs import InputError
from pabal.shield import ACTION_HIGH, ACTION_LOW, BicycleParams, SafetyShield, Status

DENSITIES = ("sparse", "dense")
DEFAULT_POLICY = Path("policies/dsac-safe.pt")
DEFAULT_LAM = 0.5
SNAPSHOTS = 6
FRAME_EVERY = 10  # steps (1 s) between the rendered frames the snapshots are chosen from
DT = BicycleParams().dt  # s: the env's step
ACCEL_DEADBAND = 0.05  # m/s²: smaller accelerations count as none when counting sign flips
STEER_DEADBAND = 1e-3  # rad: smaller wheel angle changes count as none when counting reversals
# Env settings that the demo decides, whatever the policy was trained with.
_DEMO_KWARGS = ("density", "lane_rates", "render_mode")
_INTERVENED = (Status.CORRECTED.value, Status.INFEASIBLE.value)


class DemoError(InputError):
    """The policy cannot drive this env; one printable line."""


@dataclass(frozen=True)
class StepRecord:
    """One 0.1 s step: the ego's state when the action was chosen, and the action.

    t (s), x, y (m), heading (rad, counter-clockwise from the mainline), speed (m/s);
    proposed = the policy's mean action, applied = what the env received, both [a_x (m/s²),
    delta (rad)]; status = the shield's `Status` value, or "unshielded".
    """

    t: float
    x: float
    y: float
    heading: float
    speed: float
    proposed: tuple[float, float]
    applied: tuple[float, float]
    status: str

    @property
    def intervened(self) -> bool:
        return self.status in _INTERVENED


@dataclass(frozen=True)
class DemoResult:
    """What one demonstration episode did and where its files are."""

    density: str
    seed: int
    lam: float | None
    lookahead: tuple[float, ...]  # the shield's look-ahead times (s); () one-step or no shield
    outcome: str
    sim_time: float
    steps: int
    interventions: int
    infeasible: int
    final_state: tuple[float, float, float, float]  # [x, y, heading, speed] at the end
    snapshots_png: Path
    states_png: Path
    animation_gif: Path  # and an MP4 beside it, where ffmpeg is found
    trace_json: Path
    trace: tuple[StepRecord, ...]

    @property
    def max_abs_steer_deg(self) -> float:
        """The largest front wheel angle applied, in degrees."""
        return max((abs(math.degrees(s.applied[1])) for s in self.trace), default=0.0)

    @property
    def mean_abs_steer_change_deg(self) -> float:
        """The applied wheel angle's mean change per step, in degrees (from straight ahead, as
        every episode starts): what a dithering wheel shows however small its angle."""
        return math.degrees(sum(map(abs, self._steer_changes())) / max(len(self.trace), 1))

    @property
    def steer_reversals(self) -> int:
        """Steps on which the wheel turns the other way than on the last step that turned it
        (changes beyond STEER_DEADBAND): a wheel sawing back and forth reverses on every step."""
        turns = [math.copysign(1, d) for d in self._steer_changes() if abs(d) > STEER_DEADBAND]
        return sum(a != b for a, b in itertools.pairwise(turns))

    def _steer_changes(self) -> list[float]:
        angles = [0.0, *(s.applied[1] for s in self.trace)]
        return [b - a for a, b in itertools.pairwise(angles)]

    @property
    def accel_sign_flips(self) -> int:
        """Steps whose applied a_x has the opposite sign of the step before (both beyond
        ACCEL_DEADBAND): a policy that brakes and accelerates in turn flips on every step."""
        signs = [
            math.copysign(1, s.applied[0]) for s in self.trace if abs(s.applied[0]) > ACCEL_DEADBAND
        ]
        return sum(a != b for a, b in itertools.pairwise(signs))

    @property
    def files(self) -> tuple[Path, ...]:
        mp4 = self.animation_gif.with_suffix(".mp4")
        videos = (self.animation_gif, mp4) if mp4.exists() else (self.animation_gif,)
        return (self.snapshots_png, self.states_png, *videos, self.trace_json)

    def summary_line(self) -> str:
        shield = shield_words(self.lam, self.lookahead)
        files = ", ".join(str(p) for p in self.files)
        return (
            f"{self.density}, seed {self.seed}, {shield}: {self.outcome} at {self.sim_time:.1f} s "
            f"({self.steps} steps), {self.interventions} interventions "
            f"({self.infeasible} infeasible), max |front wheel angle| "
            f"{self.max_abs_steer_deg:.1f} deg (changing {self.mean_abs_steer_change_deg:.2f} deg "
            f"per step, {self.steer_reversals} reversals), {self.accel_sign_flips} a_x sign "
            "flips; "
            f"wrote {files}"
        )


def shield_words(lam: float | None, lookahead: tuple[float, ...]) -> str:
    if lam is None:
        return "no shield"
    ahead = ", ".join(f"{t:g}" for t in lookahead)
    return f"shield lambda={lam:g}, " + (f"look-ahead {ahead} s" if ahead else "one-step")


@dataclass(frozen=True)
class Episode:
    trace: list[StepRecord]
    # Images are None unless the env renders "rgb_array" (sumo-gui's, "human", are not kept).
    frames: list[tuple[float, np.ndarray | None]]  # (t, top-down image) every FRAME_EVERY steps
    images: list[np.ndarray | None]  # the top-down image each action was chosen in
    info: dict[str, Any]  # the last step's


def run_demo(
    policy: PolicyFile,
    *,
    density: str,
    seed: int,
    lam: float | None,
    out_dir: Path,
    lookahead: tuple[float, ...] = SHIELD_LOOKAHEAD,
) -> DemoResult:
    """Drive one episode with `policy` (shielded with `lam` and `lookahead`, or unshielded if
    `lam` is None), write the snapshots, the state plots and the trace to `out_dir`."""
    if density not in DENSITIES:
        raise ValueError(f"density must be one of {DENSITIES}, got {density!r}")
    env = gym.make(pabal.env.ENV_ID, **_env_kwargs(policy.trained, density))
    try:
        episode = drive(env, policy_driver(policy, env, lam, lookahead), seed)
        fleet = [(t.name, t.color) for t in base_env(env).fleet]
    finally:
        env.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    result = _result(episode, density, seed, lam, lookahead, out_dir)
    title = _title(result)
    # Rendered as "rgb_array" (_env_kwargs): every frame is an image.
    frames = cast(list[tuple[float, np.ndarray]], episode.frames)
    images = cast(list[np.ndarray], episode.images)
    plot_snapshots(pick_frames(frames, SNAPSHOTS), fleet, title, result.snapshots_png)
    plot_states(result.trace, result.final_state, title, result.states_png)
    result.animation_gif.with_suffix(".mp4").unlink(missing_ok=True)  # not from an older run
    write_animations(images, result.trace, title, result.animation_gif)
    _write_json(result, policy, episode.info["distance"])
    return result


def policy_driver(
    policy: PolicyFile, env: gym.Env, lam: float | None, lookahead: tuple[float, ...]
) -> PolicyDriver:
    """`policy` through the shield (or unshielded if `lam` is None), checked to fit `env`."""
    _check_fits(policy, env)
    shield = None
    if lam is not None:
        shield = SafetyShield(lam=lam, footprint=True, lookahead=lookahead)
    return PolicyDriver(policy, shield, base_env(env).controls)


def _result(
    episode: Episode,
    density: str,
    seed: int,
    lam: float | None,
    lookahead: tuple[float, ...],
    out_dir: Path,
) -> DemoResult:
    trace = episode.trace
    return DemoResult(
        density=density,
        seed=seed,
        lam=lam,
        lookahead=lookahead if lam is not None else (),
        outcome=episode.info["outcome"],
        sim_time=round(episode.info["sim_time"], 6),
        steps=len(trace),
        interventions=sum(s.intervened for s in trace),
        infeasible=sum(s.status == Status.INFEASIBLE.value for s in trace),
        final_state=tuple(episode.info["ego_state"].tolist()),
        snapshots_png=out_dir / f"demo-{density}-snapshots.png",
        states_png=out_dir / f"demo-{density}-states.png",
        animation_gif=out_dir / f"demo-{density}.gif",
        trace_json=out_dir / f"demo-{density}.json",
        trace=tuple(trace),
    )


def _env_kwargs(trained: dict[str, Any], density: str) -> dict[str, Any]:
    """The env the policy was trained in (road, SUMO settings), at the demo's density."""
    same_env = trained.get("env") == pabal.env.ENV_ID
    kwargs = (trained.get("env_kwargs") or {}) if same_env else {}
    kept = {k: v for k, v in kwargs.items() if k not in _DEMO_KWARGS}
    return {**kept, "density": density, "render_mode": "rgb_array"}


def _check_fits(policy: PolicyFile, env: gym.Env) -> None:
    want = cast(gym.spaces.Box, env.observation_space).shape[0]  # the merge env's, a box
    if not policy.fits(want):
        raise DemoError(
            f"{policy.path}: the policy takes {policy.obs_dim} observations, "
            f"{pabal.env.ENV_ID} has {want}"
        )


def drive(env: gym.Env, driver: Driver, seed: int) -> Episode:
    """One episode of `env` (rendering) reset with `seed`, recorded step by step."""
    obs, info = env.reset(seed=seed)
    base = base_env(env)
    image = _render(env)
    frames: list[tuple[float, np.ndarray | None]] = [(0.0, image)]
    images: list[np.ndarray | None] = []
    trace: list[StepRecord] = []
    done = False
    driver.reset()
    while not done:
        images.append(image)  # the scene the action is chosen in
        world = base.world()
        decision = driver.act(obs, world)
        low, high = world.reachable or (ACTION_LOW, ACTION_HIGH)
        applied = np.clip(decision.action, low, high)  # as the env does
        proposed = decision.action if decision.proposed is None else decision.proposed
        trace.append(_record(info, proposed, applied, decision.status))
        action = base.command(decision.action).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        image = _render(env)
        if done or len(trace) % FRAME_EVERY == 0:
            frames.append((round(info["sim_time"], 6), image))
    return Episode(trace, frames, images, info)


def _render(env: gym.Env) -> np.ndarray | None:
    """The merge env's rendering: its top-down image under "rgb_array", else None."""
    return cast("np.ndarray | None", env.render())


def _record(
    info: dict[str, Any], proposed: np.ndarray, applied: np.ndarray, status: str
) -> StepRecord:
    x, y, phi, v = info["ego_state"].tolist()
    a_prop, d_prop = proposed.tolist()
    a_app, d_app = applied.tolist()
    t = round(info["sim_time"], 6)
    return StepRecord(t, x, y, phi, v, (a_prop, d_prop), (a_app, d_app), status)


def pick_frames(
    frames: Sequence[tuple[float, np.ndarray]], n: int
) -> list[tuple[float, np.ndarray]]:
    """Up to `n` frames nearest to evenly spaced times from the first to the last."""
    times = np.array([t for t, _ in frames])
    targets = np.linspace(times[0], times[-1], n)
    chosen = sorted({int(np.argmin(np.abs(times - target))) for target in targets})
    return [frames[i] for i in chosen]


def _title(r: DemoResult) -> str:
    head = f"{r.density} traffic, seed {r.seed}"
    end = f"{r.outcome} at t = {r.sim_time:.1f} s"
    if r.lam is None:
        return f"{head}, no shield: {end}"
    shield = f"{r.interventions} of {r.steps} actions corrected by the shield"
    return f"{head}, SDSAC λ = {r.lam:g}: {end}, {shield}"


def plot_snapshots(
    frames: Sequence[tuple[float, np.ndarray]],
    fleet: Sequence[tuple[str, tuple[float, float, float]]],
    title: str,
    out: Path,
) -> Path:
    """The frames stacked top to bottom, as in the paper's Figs. 6 and 8, with a colour key."""
    height, width = frames[0][1].shape[:2]
    fig, axes = plt.subplots(
        len(frames),
        1,
        figsize=(12.8, 0.45 + len(frames) * (0.35 + 12.8 * height / width)),
        squeeze=False,
    )
    for ax, (t, image) in zip(axes[:, 0], frames, strict=True):
        ax.imshow(image, interpolation="none")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_ylabel(f"t = {t:.1f} s", rotation=0, ha="right", va="center")
    key = [Patch(color=EGO_COLOR, label="ego")]
    key += [Patch(color=color, label=name) for name, color in fleet]
    fig.legend(handles=key, loc="lower center", ncol=len(key), frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_states(
    trace: Sequence[StepRecord], final_state: Sequence[float], title: str, out: Path
) -> Path:
    """Velocity, heading, acceleration and front wheel angle against time (Figs. 7 and 9).

    The states run to the episode's end (`final_state`); each action is drawn over the step it
    was held for, the policy's proposal dashed beneath it wherever the shield changed it.
    """
    t = np.array([s.t for s in trace] + [trace[-1].t + DT])
    applied = np.array([s.applied for s in trace] + [trace[-1].applied])
    proposed = np.array([s.proposed for s in trace] + [trace[-1].proposed])
    shown_proposed = any(s.intervened for s in trace)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    (ax_v, ax_h), (ax_a, ax_d) = axes
    ax_v.plot(t, [s.speed for s in trace] + [final_state[3]], color="C0")
    ax_h.plot(t, np.degrees([s.heading for s in trace] + [final_state[2]]), color="C0")
    for ax, column, scale in ((ax_a, 0, 1.0), (ax_d, 1, math.degrees(1.0))):
        if shown_proposed:
            ax.step(t, scale * proposed[:, column], where="post", color="C1", ls="--", lw=1.2)
        ax.step(t, scale * applied[:, column], where="post", color="C0")
    labels = ("velocity (m/s)", "heading angle (deg)", "acceleration (m/s²)")
    for ax, label in zip(axes.flat, [*labels, "front wheel angle (deg)"], strict=True):
        _shade(ax, trace)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    fig.legend(handles=_state_key(trace, shown_proposed), loc="lower center", ncol=4)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _runs(flags: Sequence[bool]) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the consecutive True entries."""
    runs, start = [], None
    for i, flag in enumerate([*flags, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append((start, i))
            start = None
    return runs


def _shade(ax: Any, trace: Sequence[StepRecord]) -> None:
    """Shade the time each corrected (light) or infeasible (dark) action was applied."""
    for status, alpha in ((Status.CORRECTED.value, 0.15), (Status.INFEASIBLE.value, 0.4)):
        for start, stop in _runs([s.status == status for s in trace]):
            ax.axvspan(trace[start].t, trace[stop - 1].t + DT, color="C3", alpha=alpha, lw=0)


def _state_key(trace: Sequence[StepRecord], shown_proposed: bool) -> list[Any]:
    key: list[Any] = [Line2D([], [], color="C0", label="ego / applied action")]
    if shown_proposed:
        key.append(Line2D([], [], color="C1", ls="--", label="policy's proposed action"))
    statuses = {s.status for s in trace}
    if Status.CORRECTED.value in statuses:
        key.append(Patch(color="C3", alpha=0.15, label="shield corrected"))
    if Status.INFEASIBLE.value in statuses:
        key.append(Patch(color="C3", alpha=0.4, label="shield infeasible"))
    return key


def _write_json(result: DemoResult, policy: PolicyFile, distance: float) -> None:
    summary = {
        "density": result.density,
        "seed": result.seed,
        "shield": result.lam is not None,
        "lam": result.lam,
        "lookahead": list(result.lookahead),
        "policy": str(policy.path),
        "trained": {k: v for k, v in policy.trained.items() if k != "config_yaml"},
        "outcome": result.outcome,
        "sim_time": result.sim_time,
        "steps": result.steps,
        "final_state": result.final_state,
        "distance": distance,
        "interventions": result.interventions,
        "infeasible": result.infeasible,
        "max_abs_steer_deg": result.max_abs_steer_deg,
        "mean_abs_steer_change_deg": result.mean_abs_steer_change_deg,
        "steer_reversals": result.steer_reversals,
        "accel_sign_flips": result.accel_sign_flips,
        "files": [p.name for p in result.files if p != result.trace_json],
    }
    rows = ",\n  ".join(json.dumps({**asdict(s), "intervened": s.intervened}) for s in result.trace)
    head = json.dumps(summary, indent=1).replace("\n", "\n ")
    text = f'{{\n "summary": {head},\n "trace": [\n  {rows}\n ]\n}}\n'  # a step per line
    result.trace_json.write_text(text)


# ------------------------------------------------------------------------ command line
def _lam(text: str) -> float:
    try:
        lam = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 < lam <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return lam


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `pabal demo` options."""
    parser.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help=f"policy file (default: {DEFAULT_POLICY})",
    )
    parser.add_argument("--density", choices=DENSITIES, required=True, help="traffic density")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    shield = parser.add_mutually_exclusive_group()
    shield.add_argument(
        "--lam",
        type=_lam,
        default=DEFAULT_LAM,
        help=f"the shield's barrier rate lambda in (0, 1] (default: {DEFAULT_LAM})",
    )
    shield.add_argument(
        "--no-shield", action="store_true", help="apply the policy's action uncorrected"
    )
    parser.add_argument(
        "--lookahead",
        type=lookahead_times,
        default=SHIELD_LOOKAHEAD,
        help="the shield's look-ahead times in s, comma-separated, or 0 for the paper's "
        f"one-step barrier (default: {','.join(map(str, SHIELD_LOOKAHEAD))})",
    )
    add_gui_arguments(parser)
    parser.add_argument(
        "--out", type=Path, default=Path("demo"), help="output directory (default: demo/)"
    )


def lookahead_times(text: str) -> tuple[float, ...]:
    """'0.3' or '0.3,1' to seconds; '0' is the paper's one-step barrier, ()."""
    try:
        times = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of seconds: {text!r}") from None
    if times == (0.0,):
        return ()
    if not all(math.isfinite(t) and t > 0.0 for t in times):
        raise argparse.ArgumentTypeError(f"look-ahead times must be > 0 s (or 0 alone): {text}")
    return times


def add_gui_arguments(parser: argparse.ArgumentParser) -> None:
    """`--gui` and `--screenshot`, shared with `pabal replay`."""
    parser.add_argument(
        "--gui",
        action="store_true",
        help="drive the same scene in sumo-gui (needs a display) instead of writing files",
    )
    parser.add_argument(
        "--screenshot", type=Path, help="with --gui: save sumo-gui's last frame to this file"
    )


def run(args: argparse.Namespace) -> int:
    """Run the demonstration `add_arguments` describes; 0 when written, 2 on a bad policy, 1 if
    SUMO fails (or no display for --gui)."""
    lam = None if args.no_shield else args.lam
    if args.screenshot and not args.gui:
        print("pabal demo: error: --screenshot needs --gui", file=sys.stderr)
        return 2
    try:
        policy = read_policy(args.policy)
        if args.gui:
            return _run_gui(policy, args, lam)
        result = run_demo(
            policy,
            density=args.density,
            seed=args.seed,
            lam=lam,
            out_dir=args.out,
            lookahead=args.lookahead,
        )
    except (PolicyFileError, DemoError) as exc:
        one_line = " ".join(str(exc).split())  # torch's unpickling errors span several lines
        print(f"pabal demo: error: {one_line}", file=sys.stderr)
        return 2
    except SumoError as exc:
        print(f"pabal demo: error: {exc}", file=sys.stderr)
        return 1
    print(result.summary_line())
    return 0


def _run_gui(policy: PolicyFile, args: argparse.Namespace, lam: float | None) -> int:
    from pabal.experiments.gui import watch

    watched = watch(
        _env_kwargs(policy.trained, args.density),
        lambda env: policy_driver(policy, env, lam, args.lookahead),
        args.seed,
        args.screenshot,
    )
    shield = shield_words(lam, args.lookahead)
    print(f"{args.density}, seed {args.seed}, {shield}: {watched.describe()}")
    return 0
