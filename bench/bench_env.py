"""Throughput and memory of the SUMO merge env, against bare libsumo and highway-env merge-v1.

    python bench/bench_env.py                      # a few minutes
    python bench/bench_env.py --memory-steps 100000

Times are the CPU time of this (single-threaded) process, so other load on a shared machine does
not distort them; on an idle core they equal wall time. Simulated seconds per second compare the
envs fairly: this env advances 0.1 s per step, highway-env's merge-v1 1 s per policy step (15 Hz
simulation, policy at 1 Hz). Actions are drawn up front with numpy, so the policy costs nothing;
"random" is uniform over the action box (most episodes then end within a few steps, so resets
weigh in), "gentle" keeps the wheel angle within +-0.02 rad so episodes run long and the
per-step cost dominates.
"""

from __future__ import annotations

import argparse
import resource
import time
from collections.abc import Callable

import numpy as np

import pabal.env
from pabal.env import OnRampMergeEnv
from pabal.env.network import RoadGeometry
from pabal.env.traffic import FLEET, StartSpeed, TrafficSource, resolve_rates

STEP_S = 0.1


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def drive(env: OnRampMergeEnv, actions: np.ndarray, on_step: Callable[[int], None] | None = None):
    """Step through `actions`, resetting at episode ends; returns (CPU s, episodes)."""
    env.reset(seed=0)
    episodes = 0
    start = time.process_time()
    for k, action in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            episodes += 1
        if on_step is not None:
            on_step(k)
    return time.process_time() - start, episodes


def random_actions(n: int, steer: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-3.0, 3.0, n), rng.uniform(-steer, steer, n)])


def run_env(density: str, steps: int, steer: float, **kwargs) -> tuple[float, int]:
    """(steps/s, episodes) of one run with fresh random actions of the given wheel-angle range."""
    env = OnRampMergeEnv(density=density, **kwargs)
    try:
        cpu, episodes = drive(env, random_actions(steps, steer, 1))
    finally:
        env.close()
    return steps / cpu, episodes


def run_bare(density: str, steps: int) -> tuple[float, int]:
    """(steps/s, vehicles at the end) of libsumo.simulationStep on the same network with the
    same traffic source, no ego and no env."""
    import libsumo

    env = OnRampMergeEnv(density=density)
    args = env.sumo_args(0)
    env.close()
    rates = resolve_rates(density, None, RoadGeometry().main_lanes)
    traffic = TrafficSource(rates, FLEET, StartSpeed(), np.random.default_rng(0))
    traffic.restart(0.0)
    libsumo.start(["sumo", *args])
    try:
        for k in range(200):
            traffic.emit(libsumo, k * STEP_S)
            libsumo.simulationStep()
        start = time.process_time()
        for k in range(200, 200 + steps):
            traffic.emit(libsumo, k * STEP_S)
            libsumo.simulationStep()
        cpu = time.process_time() - start
        vehicles = libsumo.vehicle.getIDCount()
    finally:
        libsumo.close()
    return steps / cpu, vehicles


def run_highway(steps: int) -> tuple[float, float]:
    """(policy steps/s, simulated s per policy step) of highway-env merge-v1, random actions."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers merge-v1)

    env = gym.make("merge-v1")
    sim_per_step = 1.0 / env.unwrapped.config["policy_frequency"]
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.process_time()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    cpu = time.process_time() - start
    env.close()
    return steps / cpu, sim_per_step


def best_and_median(rates: list[float]) -> tuple[float, float]:
    ordered = sorted(rates)
    return ordered[-1], ordered[(len(ordered) - 1) // 2]


def bench_memory(density: str, steps: int) -> None:
    env = OnRampMergeEnv(density=density)
    marks: list[float] = []
    every = max(steps // 10, 1)
    warm = random_actions(2000, 0.02, 3)
    try:
        drive(env, warm)
        base = rss_mb()
        cpu, episodes = drive(
            env,
            random_actions(steps, 0.02, 2),
            lambda k: marks.append(rss_mb()) if (k + 1) % every == 0 else None,
        )
    finally:
        env.close()
    trace = " ".join(f"{m - base:+.1f}" for m in marks)
    print(
        f"RSS over {steps} steps ({episodes} episodes, {cpu:.0f} s): {base:.1f} MB at start, "
        f"growth {marks[-1] - base:+.1f} MB; every {every} steps: {trace}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--steps", type=int, default=20000, help="env and libsumo steps")
    parser.add_argument("--density", default="medium", choices=sorted(pabal.env.DENSITY_PRESETS))
    parser.add_argument("--highway-steps", type=int, default=300)
    parser.add_argument("--memory-steps", type=int, default=20000)
    parser.add_argument(
        "--repeat", type=int, default=3, help="rounds of all measurements; the best is reported"
    )
    parser.add_argument(
        "--whole-lanes", action="store_true", help="env with lateral_resolution=None (no sublanes)"
    )
    args = parser.parse_args()
    env_kwargs = {"lateral_resolution": None} if args.whole_lanes else {}
    try:
        import highway_env  # noqa: F401
    except ImportError:
        highway = False
        print("highway-env not installed: its comparison is skipped")
    else:
        highway = True
    print(f"density {args.density}, {args.steps} steps, {args.repeat} interleaved rounds\n")
    # simulated seconds per second, and the simulated seconds of one step
    results: dict[str, list[float]] = {"random": [], "gentle": [], "bare": [], "highway": []}
    step_s = {"random": STEP_S, "gentle": STEP_S, "bare": STEP_S, "highway": 1.0}
    notes: dict[str, str] = {}
    for _ in range(args.repeat):
        for label, steer in (("random", 0.7), ("gentle", 0.02)):
            rate, episodes = run_env(args.density, args.steps, steer, **env_kwargs)
            results[label].append(rate * STEP_S)
            notes[label] = f"{episodes} episodes, {args.steps / max(episodes, 1):.1f} steps each"
        rate, vehicles = run_bare(args.density, args.steps)
        results["bare"].append(rate * STEP_S)
        notes["bare"] = f"{vehicles} vehicles at the end"
        if highway:
            rate, step_s["highway"] = run_highway(args.highway_steps)
            results["highway"].append(rate * step_s["highway"])
            notes["highway"] = f"{step_s['highway']:g} s per policy step"
    names = {
        "random": "env, random actions",
        "gentle": "env, gentle actions",
        "bare": "bare libsumo simulationStep",
        "highway": "highway-env merge-v1",
    }
    best = {}
    for key, rates in results.items():
        if rates:
            best[key], median = best_and_median(rates)
            print(
                f"{names[key]:<29} {best[key] / step_s[key]:9.1f} steps/s  {best[key]:7.1f} sim s/s"
                f"  (median {median:.1f} sim s/s; {notes[key]})"
            )
    print()
    for key in ("random", "gentle"):
        line = f"{key}: {best[key] / best['bare']:5.1%} of bare libsumo"
        if highway:
            line += f", {best[key] / best['highway']:5.1f}x highway-env in sim s/s"
        print(line)
    print()
    bench_memory(args.density, args.memory_steps)


if __name__ == "__main__":
    main()
