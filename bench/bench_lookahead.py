"""The shield's look-ahead, chosen on validation scenes: SDSAC (the committed policy with
r_safe, lambda 0.5) on scenes disjoint from Table 3's, for several look-ahead settings.

    python bench/bench_lookahead.py --trials 2000 --lookahead none 0.3 0.5 1.0 0.5,1.0

Scenes are seeds from `eval.first_seed` (1,000,000, the evaluator's validation scenes) on;
Table 3 uses 0 to 9,999. Prints each setting's outcome rates with Wilson 95% intervals.
"""

from __future__ import annotations

import argparse
import collections
import multiprocessing as mp
import time
from pathlib import Path

from pabal.config import EvalConfig
from pabal.experiments.stats import OUTCOMES, wilson


def run_setting(job: tuple[str, float, int, int, str]) -> tuple[str, collections.Counter, float]:
    """All trials of one look-ahead setting in this worker's env."""
    import gymnasium as gym
    import torch

    import pabal.env
    from pabal.experiments.policy_file import read_policy
    from pabal.experiments.trials import PolicyDriver, run_trial
    from pabal.shield import SafetyShield

    name, lam, first, trials, policy = job
    torch.set_num_threads(1)
    lookahead = () if name == "none" else tuple(float(t) for t in name.split(","))
    env = gym.make(pabal.env.ENV_ID, density="medium")
    shield = SafetyShield(lam=lam, footprint=True, lookahead=lookahead)
    driver = PolicyDriver(read_policy(Path(policy)), shield, env.unwrapped.controls)
    counts: collections.Counter = collections.Counter()
    for seed in range(first, first + trials):
        counts[run_trial(env, driver, name, seed).outcome] += 1
    env.close()
    return name, counts, shield.metrics()["shield/solve_ms_p99"]


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--lookahead", nargs="+", default=["none", "0.3", "0.5", "1.0"])
    parser.add_argument("--lam", type=float, default=0.5)
    parser.add_argument("--policy", default="policies/dsac-safe.pt")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    first = EvalConfig().first_seed
    jobs = [(name, args.lam, first, args.trials, args.policy) for name in args.lookahead]
    start = time.monotonic()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(run_setting, jobs, chunksize=1)
    print(
        f"SDSAC lambda = {args.lam}, {args.trials} validation scenes (seeds {first}..."
        f"{first + args.trials - 1}), {time.monotonic() - start:.0f} s"
    )
    print(f"{'look-ahead (s)':<16}" + "".join(f"{o:>24}" for o in OUTCOMES) + "  shield p99 ms")
    for name, counts, p99 in results:
        cells = []
        for outcome in OUTCOMES:
            ci = wilson(counts[outcome], args.trials)
            cells.append(f"{100 * ci.value:6.2f} [{100 * ci.low:5.2f}, {100 * ci.high:5.2f}]")
        print(f"{name:<16}" + "".join(f"{c:>24}" for c in cells) + f"  {p99:12.2f}")


if __name__ == "__main__":
    main()
