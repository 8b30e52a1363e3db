"""`pabal-monitor TARGET`: watch a running cluster, or summarize a run directory.

TARGET is a cluster config (live view over Zenoh) or a run directory such as runs/<name>
(summary and training-curve plots). `--connect ENDPOINT --run RUN_ID` watches without a config.

Exit codes: 0 every process alive (or summary written); 1 some process not alive (late, dead,
starting, stopping, stopped or missing); 2 bad command line, config or path; 3 no process of
the run seen at all (nothing listening at the endpoint, or a wrong run id).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console

from pabal.config import TrainConfig, load_config
from pabal.inputs import InputError

if TYPE_CHECKING:  # the live side imports Zenoh; a summary or a usage error does not need it
    from pabal.monitor.live import ZenohSource
    from pabal.monitor.state import Limits, Tracker

EXIT_OK, EXIT_UNHEALTHY, EXIT_USAGE, EXIT_NO_CLUSTER = 0, 1, 2, 3
STATUS_CODES = {"ok": EXIT_OK, "unhealthy": EXIT_UNHEALTHY, "no-cluster": EXIT_NO_CLUSTER}
DEFAULT_WAIT_S = 3.0
PLAIN_INTERVAL_S = 10.0


class UsageError(Exception):
    """A command-line problem, printable as one line."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="pabal-monitor",
        description="Watch a running PABAL cluster, or summarize a finished run directory.",
        epilog="Exit codes: 0 every process alive (or summary written); 1 a process not alive "
        "(late, dead, starting, stopping, stopped or missing); 2 bad input; 3 no process of "
        "the run seen. See docs/monitor.md.",
    )
    parser.add_argument(
        "target",
        nargs="?",
        type=Path,
        help="cluster config (YAML) to watch, or a run directory (runs/<name>) to summarize",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint of the run's router, e.g. tcp/10.0.0.1:7447 (repeatable; "
        "default: the config's cluster.connect or cluster.listen)",
    )
    parser.add_argument("--run", metavar="RUN_ID", help="run id to watch (default: run.name)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value as pabal-launch does, e.g. --set run.name=NAME",
    )
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.add_argument(
        "--json",
        action="store_true",
        help="JSON instead of a table (watching without --once: one object per line)",
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=DEFAULT_WAIT_S,
        metavar="S",
        help=f"--once: seconds to listen before the snapshot (default {DEFAULT_WAIT_S:g})",
    )
    parser.add_argument(
        "--interval",
        type=float,
        metavar="S",
        help="seconds between frames (default 1 on a terminal, 10 otherwise)",
    )
    parser.add_argument(
        "--no-plots", action="store_true", help="run directory: print the summary only"
    )
    args = parser.parse_args(argv)
    if args.wait <= 0 or (args.interval is not None and args.interval <= 0):
        parser.error("--wait and --interval must be positive")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.target is not None and args.target.is_dir():
            return _summary(args)
        return _live(args)
    except (InputError, UsageError) as exc:
        print(f"pabal-monitor: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_OK
    except BrokenPipeError:  # `pabal-monitor ... | head`: the reader left, nothing to report
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (keeps the exit flush quiet)
        return EXIT_OK


# ------------------------------------------------------------------------ run directory
def _summary(args: argparse.Namespace) -> int:
    from pabal.monitor.summary import (
        SummaryError,
        is_run_dir,
        print_summary,
        summarize,
        write_plots,
    )

    root: Path = args.target
    if not is_run_dir(root):
        raise UsageError(
            f"{root}: neither a config file nor a run directory "
            "(a run directory holds metrics.csv, events.jsonl or config.yaml)"
        )
    if args.connect or args.run or args.overrides or args.once:
        raise UsageError("--connect, --run, --set and --once are for watching a cluster")
    try:
        summary = summarize(root)
        if not args.no_plots:
            plots = write_plots(root)
            summary = replace(summary, plots=[str(p.relative_to(root)) for p in plots])
    except SummaryError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print_summary(summary, Console())
    return EXIT_OK


# ------------------------------------------------------------------------ live
def _resolve(args: argparse.Namespace) -> tuple[TrainConfig | None, str, list[str]]:
    """The config (if any), the run id and the endpoints to watch."""
    cfg = None
    if args.target is not None:
        if not args.target.exists():
            raise UsageError(f"{args.target}: no such file or directory")
        cfg = load_config(args.target, args.overrides)
        if cfg.mode != "cluster":
            raise UsageError(
                f"{args.target}: mode is {cfg.mode!r}, so there is no cluster to watch; "
                f"summarize its run directory instead: pabal-monitor {cfg.run.dir / cfg.run.name}"
            )
    elif args.overrides:
        raise UsageError("--set needs a config file")
    run = args.run or (cfg.run.name if cfg is not None else None)
    endpoints = args.connect or (cfg.cluster.endpoints if cfg is not None else [])
    if run is None or not endpoints:
        raise UsageError("give a cluster config, a run directory, or both --connect and --run")
    return cfg, run, list(endpoints)


def _live(args: argparse.Namespace) -> int:
    from pabal.messages import Scope
    from pabal.monitor import live
    from pabal.monitor.state import Limits, Thresholds, Tracker, expected_processes
    from pabal.monitor.summary import eval_history

    cfg, run, endpoints = _resolve(args)
    thresholds = Thresholds()
    limits = Limits()
    expected = {}
    if cfg is not None:
        thresholds = Thresholds.from_config(cfg.cluster)
        limits = Limits.from_config(cfg)
        expected = expected_processes(cfg)
    if args.once:
        thresholds = replace(thresholds, grace_s=min(thresholds.late_s, args.wait))
    tracker = Tracker(run, time.monotonic(), expected, thresholds, limits)
    if cfg is not None and run == cfg.run.name:
        for ev in eval_history(cfg.run.dir / cfg.run.name):
            tracker.observe_eval(ev, None)
    tls = live.monitor_tls(cfg) if cfg is not None else None
    connect_timeout = args.wait if args.once else 2.0
    scope = Scope.of(cfg) if cfg is not None else None
    source = live.ZenohSource(run, endpoints, tls, connect_timeout, scope)
    console = Console()
    try:
        if args.once:
            return _once(args, source, tracker, console, limits)
        interval = args.interval or (1.0 if console.is_terminal else PLAIN_INTERVAL_S)
        if args.json:
            live.watch_json(source, tracker, interval, lambda line: print(line, flush=True))
        elif console.is_terminal:
            live.watch_live(source, tracker, console, interval, limits)
        else:
            live.watch_plain(source, tracker, console, interval, limits)
    finally:
        source.close()
    return EXIT_OK


def _once(
    args: argparse.Namespace,
    source: ZenohSource,
    tracker: Tracker,
    console: Console,
    limits: Limits,
) -> int:
    from pabal.monitor.live import listen
    from pabal.monitor.view import ascii_only, render

    snap = listen(source, tracker, args.wait)
    if args.json:
        print(json.dumps(snap.to_dict(), indent=2))
    else:
        console.print(render(snap, console.width, limits, ascii_only=ascii_only(console)))
    return STATUS_CODES[snap.status]


if __name__ == "__main__":
    sys.exit(main())
