"""Time to a merging policy: PABAL against Stable-Baselines3's SAC, same machine, same budget.

    python bench/bench_time_to_quality.py [--minutes 30] [--config configs/merge-2core.yaml]
        [--eval-interval 5000] [--out runs/time-to-quality] [--plot docs/img/time-to-quality.png]
        [--peers sb3|none] [--pabal single --pabal 1/1/1 ...]

Trains, one after the other, for the same wall-clock budget each:
  - SB3's SAC, single-process, with the config's recipe where SB3 has the knob: the same
    networks (hidden_layers x hidden_units), batch, gamma, learning rate, tau, n-step returns,
    replay capacity, warm-up length, automatic entropy, torch threads, and the same env and
    reward; one gradient step per env step, as PABAL's single mode;
  - PABAL: `pabal-launch CONFIG` as a user runs it, stopped with SIGINT when the budget ends;
    with `--pabal A/B/L` (repeatable) also as a cluster of that topology on loopback.
Both are evaluated every `--eval-interval` updates on the config's validation scenes
(eval.first_seed, eval.episodes; mean action), evaluation time inside the budget. Prints the
success rate at each point against wall clock for both and the first time each reaches 80% and
90%, and draws the two curves. SB3's warm-up acts uniformly at random (it has no other kind).
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import torch

from pabal import builder, metrics
from pabal.config import TrainConfig, load_config
from pabal.monitor.summary import read_rows
from pabal.testing.ports import free_port

LAUNCH = str(Path(sys.executable).with_name("pabal-launch"))
THRESHOLDS = (80, 90)
Point = dict[str, float]  # {"minutes", "updates", "success"}


def evaluate_sb3(model, env, cfg: TrainConfig) -> Counter[str]:
    """Outcomes of the mean-action policy on the validation scenes."""
    outcomes: Counter[str] = Counter()
    for i in range(cfg.eval.episodes):
        obs, _ = env.reset(seed=cfg.eval.first_seed + i)
        done, info = False, {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        outcomes[str(info.get("outcome", ""))] += 1
    return outcomes


def train_sb3(cfg: TrainConfig, minutes: float, interval: int, out: Path) -> list[Point]:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    started = time.monotonic()
    torch.set_num_threads(cfg.run.threads)
    env, eval_env = builder.make_env(cfg.env), builder.make_env(cfg.env, for_eval=True)
    a, b = cfg.algo, cfg.buffer
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=a.actor_lr.start,
        buffer_size=b.capacity,
        learning_starts=b.warmup_steps,
        batch_size=a.batch_size,
        tau=a.tau,
        gamma=a.gamma,
        n_steps=a.n_step,
        policy_kwargs={"net_arch": [a.hidden_units] * a.hidden_layers},
        seed=cfg.run.seed,
        device="cpu",
    )
    points: list[Point] = []
    log = out / "sb3-evals.jsonl"
    log.parent.mkdir(parents=True, exist_ok=True)

    class Schedule(BaseCallback):
        def _on_step(self) -> bool:
            updates = self.num_timesteps - b.warmup_steps
            if updates > 0 and updates % interval == 0:
                outcomes = evaluate_sb3(self.model, eval_env, cfg)
                point = {
                    "minutes": (time.monotonic() - started) / 60,
                    "updates": updates,
                    "success": 100 * outcomes["success"] / cfg.eval.episodes,
                }
                points.append(point)
                with open(log, "a") as f:
                    f.write(json.dumps({**point, "outcomes": dict(outcomes)}) + "\n")
                print(f"sb3: {point}", file=sys.stderr, flush=True)
            return time.monotonic() - started < minutes * 60

    model.learn(total_timesteps=10**9, callback=Schedule())
    env.close()
    eval_env.close()
    return points


def topology_sets(topology: str) -> tuple[str, list[str]]:
    """A run name and the `--set`s for `single` (the config as it is) or A/B/L, a cluster of
    A actors, B buffers and L learners on loopback."""
    if topology == "single":
        return "pabal", []
    actors, buffers, learners = (int(n) for n in topology.split("/"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    return f"pabal-{actors}-{buffers}-{learners}", [
        "mode=cluster",
        f"topology.actors={actors}",
        f"topology.buffers={buffers}",
        f"topology.learners={learners}",
        f"cluster.listen=['{endpoint}']",
    ]


def train_pabal(
    config: Path, minutes: float, interval: int, out: Path, topology: str = "single"
) -> list[Point]:
    name, topology_set = topology_sets(topology)
    sets = [
        f"run.name={name}",
        f"run.dir={out}",
        "run.progress=false",
        f"eval.interval_updates={interval}",
        "budget.updates=1000000",
        *topology_set,
    ]
    cmd = [LAUNCH, str(config), *[x for s in sets for x in ("--set", s)]]
    started_unix = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    try:
        proc.wait(timeout=minutes * 60)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        proc.wait()
    run_dir = out / name
    evals = {}  # updates -> unix time of the evaluation's event
    for line in (run_dir / "events.jsonl").read_text().splitlines():
        event = json.loads(line)
        if event.get("event") == "eval":
            evals[event["updates"]] = event["time"]
    success = metrics.outcome_rate("success")
    return [
        {
            "minutes": (evals[r.updates] - started_unix) / 60,
            "updates": r.updates,
            "success": 100 * r.value,
        }
        for r in read_rows(run_dir)
        if r.name == success and r.updates in evals
    ]


def first_reaching(points: list[Point], threshold: float) -> Point | None:
    return next((p for p in points if p["success"] >= threshold), None)


def report(curves: dict[str, list[Point]], minutes: float) -> None:
    print(f"validation success (%) against wall clock, {minutes:g} min each")
    for name, points in curves.items():
        cells = ", ".join(f"{p['minutes']:.1f} min {p['success']:.0f}%" for p in points)
        print(f"  {name}: {cells or 'no evaluation'}")
    print("| first reaches | " + " | ".join(curves) + " |")
    print("|---" * (len(curves) + 1) + "|")
    for threshold in THRESHOLDS:
        cells = []
        for points in curves.values():
            p = first_reaching(points, threshold)
            cells.append(
                f"{p['minutes']:.1f} min ({p['updates']:,.0f} updates)" if p else "not reached"
            )
        print(f"| {threshold}% | " + " | ".join(cells) + " |")
    best = {n: max((p["success"] for p in pts), default=0.0) for n, pts in curves.items()}
    print("best: " + ", ".join(f"{n} {v:.0f}%" for n, v in best.items()))


def plot(curves: dict[str, list[Point]], path: Path, minutes: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for name, points in curves.items():
        xs = [0.0, *(p["minutes"] for p in points)]
        ys = [0.0, *(p["success"] for p in points)]
        ax.plot(xs, ys, marker="o", markersize=3, label=name)
    for threshold in THRESHOLDS:
        ax.axhline(threshold, color="grey", linewidth=0.6, linestyle=":")
    ax.set(xlabel="wall clock (min)", ylabel="validation success (%)", xlim=(0, minutes))
    ax.set_ylim(0, 100)
    ax.legend(loc="lower right")
    ax.set_title("Time to a merging policy on this machine")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    print(f"plot: {path}")


def _topology(text: str) -> str:
    if text != "single" and not re.fullmatch(r"[1-9][0-9]*/[1-9][0-9]*/[1-9][0-9]*", text):
        raise argparse.ArgumentTypeError(f"{text!r}: single, or A/B/L such as 1/1/1")
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--config", type=Path, default=Path("configs/merge-2core.yaml"))
    parser.add_argument("--eval-interval", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=Path("runs/time-to-quality"))
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument(
        "--pabal",
        action="append",
        default=None,
        type=_topology,
        metavar="TOPOLOGY",
        help="single (the config as it is) or A/B/L actors/buffers/learners; repeatable "
        "(default: single)",
    )
    parser.add_argument("--peers", choices=("sb3", "none"), default="sb3")
    args = parser.parse_args()
    if args.minutes <= 0 or args.eval_interval < 1:
        parser.error("--minutes must be positive and --eval-interval at least 1")
    if args.out.exists():
        parser.error(f"--out {args.out} exists; name a new directory")
    cfg = load_config(args.config)
    curves = {}
    if args.peers == "sb3":
        curves["Stable-Baselines3 SAC"] = train_sb3(cfg, args.minutes, args.eval_interval, args.out)
    for topology in args.pabal or ["single"]:
        label = f"PABAL {topology}"
        curves[label] = train_pabal(
            args.config, args.minutes, args.eval_interval, args.out, topology
        )
    (args.out / "curves.json").write_text(json.dumps(curves, indent=1))
    report(curves, args.minutes)
    if args.plot is not None:
        plot(curves, args.plot, args.minutes)


if __name__ == "__main__":
    main()
