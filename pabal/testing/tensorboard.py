"""Reading a run's TensorBoard events back with TensorBoard's own reader, to check them against
metrics.csv."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

from pabal.rundir import BY_ENV_STEPS

Series = dict[str, list[tuple[int, float]]]  # tag -> [(step, value)]


def tensorboard_scalars(tb_dir: Path) -> Series:
    """Every scalar series in a run's tb/ directory, as TensorBoard loads it."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0})  # 0: keep them all
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def metrics_series(run_dir: Path) -> Series:
    """metrics.csv as the series TensorBoard should hold: by updates under each name, and by
    env steps under `by_env_steps/<name>`."""
    out: Series = defaultdict(list)
    with open(run_dir / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            value = float(row["value"])
            out[row["name"]].append((int(row["updates"]), value))
            out[f"{BY_ENV_STEPS}/{row['name']}"].append((int(row["env_steps"]), value))
    return dict(out)


def mismatches(run_dir: Path) -> list[str]:
    """How the run's TensorBoard events differ from its metrics.csv (values to csv's 6
    significant digits); empty when they agree."""
    expected, found = metrics_series(run_dir), tensorboard_scalars(run_dir / "tb")
    problems = [f"tags only in metrics.csv: {sorted(expected.keys() - found.keys())}"]
    problems += [f"tags only in tb/: {sorted(found.keys() - expected.keys())}"]
    problems = [p for p in problems if not p.endswith("[]")]
    for tag in expected.keys() & found.keys():
        want, got = sorted(expected[tag]), sorted(found[tag])
        steps_differ = [s for s, _ in want] != [s for s, _ in got]
        values_differ = not steps_differ and any(
            abs(a - b) > 1e-5 * max(1.0, abs(a)) for (_, a), (_, b) in zip(want, got, strict=True)
        )
        if steps_differ or values_differ:
            problems.append(f"{tag}: metrics.csv {want[:3]}... tb {got[:3]}...")
    return problems
