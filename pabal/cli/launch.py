"""`pabal-launch CONFIG`: start a training run described by a config file.

Exit codes: 0 done, 1 the run failed (e.g. no final checkpoint could be written, or a cluster
process kept crashing), 2 bad config or command line, 130 interrupted (after a final
checkpoint).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pabal.config import ConfigError, TrainConfig, load_config

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="pabal-launch", description=" ".join(__doc__.split("\n\n")[0].split())
    )
    parser.add_argument(
        "config", type=Path, help="training config (YAML), e.g. configs/single.yaml"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set algo.gamma=0.98 (repeatable)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run named by the config from its last checkpoint and saved config",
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
    cfg = load_config(args.config, args.overrides)
    if args.resume:
        from pabal.rundir import RunDir

        cfg = RunDir.load_config(cfg.run.dir / cfg.run.name, args.overrides)
    return cfg


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        cfg = resolve(args)
        node = _node(cfg, args.node)
        if args.dry_run:
            return _dry_run(cfg)
        if cfg.mode == "cluster":
            return _launch_cluster(cfg, node, args.resume)
        return _train(cfg, args.resume)
    except ConfigError as exc:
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


def _launch_cluster(cfg: TrainConfig, node: str, resume: bool) -> int:
    from pabal.rundir import RunDir
    from pabal.runtime.launcher import Launcher, check_listen_free

    if node == cfg.cluster.leader:
        check_listen_free(cfg)
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=resume)
    run_dir.save_config(cfg)
    launcher = Launcher(cfg, node, run_dir, RunDir.config_path(run_dir.root))
    try:
        code = launcher.run()
    finally:
        run_dir.close()
    print(f"{'interrupted' if launcher.interrupted else 'stopped'}; run directory {run_dir.root}")
    return code


def _train(cfg: TrainConfig, resume: bool) -> int:
    from pabal.rundir import RunDir
    from pabal.single import SingleProcessTrainer

    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=resume)
    run_dir.save_config(cfg)
    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    last = summary.evaluations[-1].score if summary.evaluations else float("nan")
    print(
        f"{'interrupted' if summary.interrupted else 'done'}: {summary.env_steps:,} env steps, "
        f"{summary.updates:,} updates, {summary.episodes} episodes, last eval {last:.2f}; "
        f"run directory {summary.run_dir}"
    )
    if summary.checkpoint_error:
        print(f"pabal-launch: error: final {summary.checkpoint_error}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_INTERRUPTED if summary.interrupted else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
