"""`pabal-launch CONFIG`: start a training run described by a config file.

Exit codes: 0 done, 1 the run failed (e.g. no final checkpoint could be written, or a cluster
process kept crashing), 2 bad input (a config, the command line, an input file that cannot be
read, or `--resume` of checkpoints none of which verifies), 130 interrupted (after a final
checkpoint).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pabal.bundled import config_names, find_config
from pabal.config import ConfigError, TrainConfig, load_config, placement
from pabal.inputs import InputError
from pabal.rundir import RunDir, set_aside

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="pabal-launch", description=" ".join(__doc__.split("\n\n")[0].split())
    )
    parser.add_argument(
        "config",
        type=Path,
        help="training config (YAML), e.g. configs/single.yaml, or a bundled config's name: "
        f"{', '.join(config_names())}",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set algo.gamma=0.98 (repeatable)",
    )
    start = parser.add_mutually_exclusive_group()
    start.add_argument(
        "--resume",
        action="store_true",
        help="continue the run named by the config from its newest checkpoint that verifies, "
        "with its saved config",
    )
    start.add_argument(
        "--fresh",
        action="store_true",
        help="start the run named by the config over; a run already in its directory is moved "
        "to <name>.old-N, not deleted",
    )
    parser.add_argument(
        "--node",
        help="cluster mode: start only this node's processes (one launcher per machine)",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the resolved config and the process plan"
    )
    return parser.parse_args(argv)


def resolve(args: argparse.Namespace) -> TrainConfig:
    cfg = load_config(find_config(args.config), args.overrides)
    if args.resume:
        cfg = RunDir.load_config(cfg.run.dir / cfg.run.name, args.overrides)
    return cfg


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        cfg = resolve(args)
        node = _node(cfg, args.node)
        if args.dry_run:
            return _dry_run(cfg)
        run_dir = _open_run_dir(cfg, node, args.resume, args.fresh)
        if cfg.mode == "cluster":
            return _launch_cluster(cfg, node, run_dir)
        return _train(cfg, run_dir)
    except InputError as exc:  # a config problem or an input file that cannot be read
        print(f"pabal-launch: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG


def _node(cfg: TrainConfig, node: str | None) -> str:
    names = [n.name for n in cfg.cluster.nodes]
    if node is None:
        if cfg.mode == "cluster" and len(names) > 1:
            raise ConfigError(f"--node: this cluster has nodes {', '.join(names)}; name one")
        return names[0]
    if cfg.mode != "cluster":
        raise ConfigError("--node: only for mode: cluster")
    if node not in names:
        raise ConfigError(f"--node: {node!r} is not a node of this cluster ({', '.join(names)})")
    return node


def _dry_run(cfg: TrainConfig) -> int:
    from pabal.config import dump_config

    print(dump_config(cfg), end="")
    if cfg.mode == "cluster":
        from pabal.runtime.launcher import describe_plan

        print("---")
        print(describe_plan(cfg, cfg.run.dir / cfg.run.name / "config.yaml"))
    return EXIT_OK


def _open_run_dir(cfg: TrainConfig, node: str, resume: bool, fresh: bool) -> RunDir:
    """The run's directory, after what `--fresh` and `--resume` ask for: an earlier run moved
    aside; the checkpoints verified, on the node whose owner writes them. Either says what it
    did in one line."""
    root = cfg.run.dir / cfg.run.name
    if cfg.mode == "cluster" and node == cfg.cluster.leader:
        from pabal.runtime.launcher import check_listen_free

        check_listen_free(cfg)
    if fresh and (aside := set_aside(root)) is not None:
        print(f"pabal-launch: {root} held a run: moved to {aside}", file=sys.stderr)
    if resume and (cfg.mode == "single" or ("owner", 0) in placement(cfg)[node]):
        note = _resume_from(root / "checkpoints")
        if note is not None:
            print(f"pabal-launch: {note}", file=sys.stderr)
    run_dir = RunDir(root, resume=resume)
    run_dir.save_config(cfg)
    return run_dir


def _resume_from(directory: Path) -> str | None:
    """What a resume continues from, when it is not the index's newest checkpoint; refuses
    (ConfigError) when checkpoints were written and none verifies."""
    from pabal.checkpoint import CheckpointError, NoCheckpoint, recover

    try:
        found = recover(directory)
    except NoCheckpoint:
        return f"{directory}: no checkpoint yet (stopped before its first): starting at updates 0"
    except CheckpointError as exc:
        raise ConfigError(
            f"--resume: {exc}; --fresh starts the run over (this one is moved aside)"
        ) from None
    return f"{directory}: {found.describe()}" if found.problems or found.rebuilt else None


def _evaluations(root: Path) -> str:
    """The run's final and best evaluation, over all its sessions, or that none ran: read from
    its directory, where single mode and a cluster's leader record them alike."""
    from pabal.monitor.summary import eval_line, summarize

    try:
        return eval_line(summarize(root))
    except InputError as exc:
        return f"evaluations unknown ({exc})"


def _launch_cluster(cfg: TrainConfig, node: str, run_dir: RunDir) -> int:
    from pabal.runtime.launcher import Launcher

    launcher = Launcher(cfg, node, run_dir, RunDir.config_path(run_dir.root))
    try:
        code = launcher.run()
    finally:
        run_dir.close()
    stopped = "interrupted" if launcher.interrupted else "stopped"
    leader = cfg.cluster.leader
    evals = _evaluations(run_dir.root) if node == leader else f"evaluations are on node {leader}"
    print(f"{stopped}; {evals}; run directory {run_dir.root}")
    return code


def _train(cfg: TrainConfig, run_dir: RunDir) -> int:
    from pabal.single import SingleProcessTrainer

    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    print(
        f"{'interrupted' if summary.interrupted else 'done'}: {summary.env_steps:,} env steps, "
        f"{summary.updates:,} updates, {summary.episodes} episodes; "
        f"{_evaluations(run_dir.root)}; run directory {run_dir.root}"
    )
    if summary.checkpoint_error:
        print(f"pabal-launch: error: final {summary.checkpoint_error}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_INTERRUPTED if summary.interrupted else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
