"""Learning parity: the same config trained in single-process mode, as a 1/1/1 cluster and as
the default 6/4/6 cluster, for the same number of updates and several seeds.

    python bench/bench_learning.py [--config configs/cluster.yaml] [--updates 5000]
        [--seeds 0 1 2] [--eval-interval 1000] [--modes single 1/1/1 6/4/6 ...]
        [--set KEY=VALUE ...] [--out DIR]

Each run is `pabal-launch CONFIG --set ...` (so what is measured is what a user runs), one after
another; a finished run is reused when the command is repeated with the same --out. Prints the
evaluation curves side by side (mean over seeds, sd in brackets; with the merge env also the
validation success rate, per seed too), then per mode the final score,
its difference from and ratio to single mode's (scores are returns: with negative ones
a ratio below 1 is better), updates per second (wall clock of the whole run, start-up
included) and from the first evaluation on (start-up and warm-up left out), each with its
ratio to single mode's, and the fraction of gradients the owner dropped as
stale. Ratios are within this invocation only.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
from pathlib import Path

from pabal import metrics
from pabal.monitor.summary import eval_series, read_rows, summarize

# The launcher of this interpreter's environment (a venv need not be activated).
LAUNCH = str(Path(sys.executable).with_name("pabal-launch"))
ONE = ["mode=cluster", "topology.actors=1", "topology.buffers=1", "topology.learners=1"]
DEFAULT = ["mode=cluster", "topology.actors=6", "topology.buffers=4", "topology.learners=6"]
LOCKSTEP = ["owner.combine=sync", "owner.rounds_in_flight=1"]
MODES = {  # name -> --set overrides
    "single": ["mode=single"],
    "1/1/1": [*ONE, "owner.combine=sync"],
    "1/1/2": [*ONE, "topology.learners=2", "owner.combine=sync"],  # a learner per core
    "6/4/6": [*DEFAULT, "owner.combine=sync"],
    "6/4/6-lockstep": [*DEFAULT, *LOCKSTEP, "owner.learners_per_round=6"],
    "6/4/6-lockstep-1": [*DEFAULT, *LOCKSTEP, "owner.learners_per_round=1"],  # learner 0 alone
    "6/4/6-4-in-flight": [*DEFAULT, "owner.combine=sync", "owner.rounds_in_flight=4"],
    "6/4/6-async": [*DEFAULT, "owner.combine=async"],
    # The learners reduce among themselves (as many compute as the node has cores).
    "1/1/2-allreduce": [*ONE, "topology.learners=2", "owner.combine=allreduce"],
    "6/4/6-allreduce": [*DEFAULT, "owner.combine=allreduce"],
}


def train(config: Path, out: Path, mode: str, seed: int, args: argparse.Namespace) -> Path:
    name = f"{mode.replace('/', '-')}-seed{seed}"
    run_dir = out / name
    if (run_dir / ".done").exists():
        return run_dir
    port = 7600 + 10 * list(MODES).index(mode) + seed
    sets = [
        *MODES[mode],
        f"run.name={name}",
        f"run.dir={out}",
        f"run.seed={seed}",
        "run.progress=false",
        f"budget.updates={args.updates}",
        f"eval.interval_updates={args.eval_interval}",
        f"cluster.listen=[tcp/127.0.0.1:{port}]",
        *args.set,
    ]
    resume = ["--resume"] if (run_dir / "config.yaml").exists() else []
    cmd = [LAUNCH, str(config), *resume, *[a for s in sets for a in ("--set", s)]]
    print(f"{mode} seed {seed}: {' '.join(cmd)}", file=sys.stderr, flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    (run_dir / ".done").touch()
    return run_dir


def stale_fraction(run_dir: Path) -> float:
    rows = read_rows(run_dir)
    dropped = max((r.value for r in rows if r.name == metrics.STALE_DROPPED), default=0.0)
    updates = max((r.updates for r in rows), default=0)
    return dropped / max(dropped + updates, 1.0)


def steady_rate(run_dir: Path) -> float:
    """Updates per second from the first evaluation on: start-up and warm-up left out."""
    rows = read_rows(run_dir)
    evals = [r for r in rows if r.name == metrics.EVAL_SCORE]
    if not evals:
        return 0.0
    first, last = evals[0], max(rows, key=lambda r: (r.updates, r.time))
    return (last.updates - first.updates) / max(last.time - first.time, 1e-9)


def fmt(values: list[float]) -> str:
    if not values:
        return "-"
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.0f} ({sd:.0f})"


Curve = dict[int, float]


def success_curve(run_dir: Path, interval: int) -> Curve:
    """Validation success (%) per evaluation point; empty for envs without outcomes."""
    rates = eval_series(read_rows(run_dir), metrics.SUCCESS_RATE, interval)
    return {u: 100 * rate for u, rate in rates.items()}


def table(title: str, curves: dict[str, list[Curve]]) -> None:
    """One row per evaluation point, one column per mode: mean over seeds (sd)."""
    points = sorted({u for per in curves.values() for c in per for u in c})
    print(f"| {title} | " + " | ".join(curves) + " |")
    print("|---" * (len(curves) + 1) + "|")
    for u in points:
        cells = [fmt([c[u] for c in curves[m] if u in c]) for m in curves]
        print(f"| {u} | " + " | ".join(cells) + " |")
    print()


def report(runs: dict[str, list[Path]], interval: int) -> None:
    curves = {
        m: [eval_series(read_rows(r), metrics.EVAL_SCORE, interval) for r in rs]
        for m, rs in runs.items()
    }
    table("updates: score", curves)
    successes = {m: [success_curve(r, interval) for r in rs] for m, rs in runs.items()}
    if any(c for per in successes.values() for c in per):
        table("updates: success %", successes)
        print("per seed, success % at each point:")
        for m, per in successes.items():
            for seed, c in enumerate(per):
                print(f"  {m} run {seed}: " + " ".join(f"{c[u]:.0f}" for u in sorted(c)))
        print()
    print(
        "| mode | final score | - single | / single | updates/s | / single "
        "| after first eval | / single | stale dropped |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    finals = {m: [c[max(c)] for c in curves[m] if c] for m in runs}
    speeds = {m: [summarize(r).updates_per_s or 0.0 for r in rs] for m, rs in runs.items()}
    base_final = statistics.fmean(finals["single"]) if finals.get("single") else None
    base_speed = statistics.fmean(speeds["single"]) if speeds.get("single") else None
    steady = {m: [steady_rate(r) for r in rs] for m, rs in runs.items()}
    base_steady = statistics.fmean(steady["single"]) if steady.get("single") else None
    for m, rs in runs.items():
        final, speed = statistics.fmean(finals[m]), statistics.fmean(speeds[m])
        ratio_final = f"{final / base_final:.2f}" if base_final else "-"
        diff_final = f"{final - base_final:+.0f}" if base_final is not None else "-"
        ratio_speed = f"{speed / base_speed:.2f}" if base_speed else "-"
        stale = statistics.fmean(stale_fraction(r) for r in rs)
        later = statistics.fmean(steady[m])
        ratio_later = f"{later / base_steady:.2f}" if base_steady else "-"
        cells = [fmt(finals[m]), diff_final, ratio_final, f"{speed:.1f}", ratio_speed]
        cells += [f"{later:.1f}", ratio_later, f"{stale:.1%}"]
        print(f"| {m} | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--config", type=Path, default=Path("configs/cluster.yaml"))
    parser.add_argument("--updates", type=int, default=5000)
    parser.add_argument("--eval-interval", type=int, default=1000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    parser.add_argument("--set", action="append", default=[], help="override for every run")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-learning"))
    args = parser.parse_args()
    runs = {m: [train(args.config, args.out, m, s, args) for s in args.seeds] for m in args.modes}
    report(runs, args.eval_interval)


if __name__ == "__main__":
    main()
