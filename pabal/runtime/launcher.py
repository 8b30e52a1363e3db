"""Cluster mode: start this node's share of a run, supervise it, and (on the leader) steer it.

Every node's launcher starts and restarts its own processes. The leader (`cluster.router_node`,
by default the first node) also runs the Zenoh router, records metrics from the run's
telemetry, shows progress, and ends the run at the budget by telling every process to stop.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from functools import partial
from pathlib import Path

import zenoh

from pabal.config import (
    ConfigError,
    TrainConfig,
    buffer_min_fill,
    group_size,
    placement,
    processes,
)
from pabal.messages import FINISH, STOP, Control, Heartbeat, Scope
from pabal.progress import TrainingProgress
from pabal.roles.rounds import round_plan
from pabal.rundir import Event, RunDir
from pabal.runtime.liveness import Liveness, Progress, Stall
from pabal.runtime.recorder import Recorder
from pabal.runtime.signals import StopRequest
from pabal.runtime.supervisor import CannotRun, Supervisor, python_module
from pabal.runtime.worker import client_transport
from pabal.transport import keys
from pabal.transport.base import Channel, Subscription

POLL_S = 0.1
# Stopped after the others, in this order: the evaluator scores a policy that crossed an
# evaluation point and the owner writes its final checkpoint while the router still carries the
# evaluation to the launcher.
STOP_LATER = (("evaluator:0", "owner:0"), ("router",))
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def describe_plan(cfg: TrainConfig, config_path: Path) -> str:
    """What `--dry-run` prints: every node, its processes and the endpoints."""
    lines = [
        f"run {cfg.run.name}: Zenoh router on node {cfg.cluster.leader} listening on "
        f"{', '.join(cfg.cluster.listen)}; processes connect to {', '.join(cfg.cluster.endpoints)}"
    ]
    for node, placed in placement(cfg).items():
        groups = processes(placed)
        lines.append(f"node {node}: {len(groups)} processes")
        for procs in groups:
            argv = worker_argv(config_path, procs)
            lines.append(f"  {process_name(procs)}  {' '.join(argv[1:])}")
    return "\n".join(lines)


def check_listen_free(cfg: TrainConfig) -> None:
    """Fail early, naming the endpoint, when the router's TCP port is already taken."""
    for endpoint in cfg.cluster.listen:
        proto, _, address = endpoint.partition("/")
        host, _, port = address.rpartition(":")
        if proto not in ("tcp", "tls") or not port.isdigit():
            continue
        family = socket.AF_INET6 if host.startswith("[") else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the router will
            try:
                s.bind((host.strip("[]"), int(port)))
            except OSError as exc:
                raise ConfigError(
                    f"cluster.listen: cannot listen on {endpoint} ({exc.strerror}); "
                    "is another run using it?"
                ) from None


def worker_argv(config_path: Path, procs: list[tuple[str, int]]) -> list[str]:
    """The worker command for one process: its first role, then any it also hosts."""
    (role, index), also = procs[0], [f"{r}:{i}" for r, i in procs[1:]]
    args = ["--config", str(config_path), "--role", role, "--index", str(index)]
    return python_module("pabal.runtime.worker", *args, *[a for p in also for a in ("--also", p)])


def process_name(procs: list[tuple[str, int]]) -> str:
    """A process is named after its first role (the owner's, when it hosts learner 0)."""
    return f"{procs[0][0]}:{procs[0][1]}"


class Launcher:
    """One node's launcher."""

    def __init__(self, cfg: TrainConfig, node: str, run_dir: RunDir, config_path: Path) -> None:
        self.cfg = cfg
        self.node = node
        self.run_dir = run_dir
        self.config_path = config_path
        self.leader = node == cfg.cluster.leader
        c = cfg.cluster
        self.supervisor = Supervisor(c.max_restarts, c.restart_backoff_s, c.fork_workers)
        everyone = [proc for procs in placement(cfg).values() for proc in procs]
        min_fill = buffer_min_fill(cfg)
        self.watch = Progress(c.stall_timeout_s, c.heartbeat_timeout_s, everyone, min_fill)
        self._stall: Stall | None = None  # the one reported last, until it is over
        self._stop: StopRequest | None = None
        self._budget_reached = False

    def _add_processes(self) -> None:
        logs = self.run_dir.root / "logs"
        if self.leader:
            argv = python_module("pabal.runtime.router", "--config", str(self.config_path))
            self.supervisor.add("router", argv, logs / "router.log", worker=False)
        for procs in processes(placement(self.cfg)[self.node]):
            argv = worker_argv(self.config_path, procs)
            name = process_name(procs)
            self.supervisor.add(name, argv, logs / f"{name.replace(':', '-')}.log")

    def _say_who_stands_by(self) -> None:
        """Learners that will compute nothing, in one line, so that adding learners never
        slows a run without a word: allreduce's standbys beyond the group, sync's spares
        beyond its rounds in flight."""
        cfg = self.cfg
        if ("owner", 0) not in placement(cfg)[self.node]:
            return
        learners = cfg.topology.learners
        plan = round_plan(cfg, learners)
        if cfg.owner.combine == "allreduce":
            cores = len(os.sched_getaffinity(0))
            kind, fields = "standby", {"computing": group_size(cfg), "cores": cores}
        elif plan is not None:
            rounds, per_round = plan.rounds_in_flight, plan.per_round or learners
            kind, fields = (
                "spares",
                {"computing": plan.active, "rounds": rounds, "per_round": per_round},
            )
        else:
            return
        if fields["computing"] < learners:
            fields["learners"] = learners
            self.run_dir.event(kind, **fields)
            print(f"pabal-launch: {Event(kind, fields).line()}", flush=True)

    def run(self) -> int:
        self._stop = StopRequest()
        self._add_processes()
        self.supervisor.start_all()
        try:
            transport = client_transport(self.cfg, f"launcher-{self.node}", "launcher")
        except zenoh.ZError:  # no router within the connect timeout: stop what was started
            self.supervisor.stop_all(self.cfg.cluster.shutdown_timeout_s)
            where = ", ".join(self.cfg.cluster.endpoints)
            message = f"cannot reach the Zenoh router at {where}; is {self.cfg.cluster.leader} up?"
            self.run_dir.event("cannot_run", reason=message)
            print(f"pabal-launch: error: {message}")
            return EXIT_FAILED
        transport.scope = Scope.of(self.cfg)
        control: Subscription[Control] = transport.subscribe(Channel.CONTROL)
        self._heartbeats: Subscription[Heartbeat] = transport.subscribe_key(
            keys.all_heartbeats(self.cfg.run.name), Channel.HEARTBEAT
        )
        c = self.cfg.cluster
        self._liveness = Liveness(c.heartbeat_timeout_s, c.startup_timeout_s)
        recorder = Recorder(self.cfg, self.run_dir, transport) if self.leader else None
        progress = TrainingProgress(self.cfg, enabled=self.cfg.run.progress and self.leader)
        code = EXIT_OK
        self.run_dir.event("node_started", node=self.node, processes=len(self.supervisor.children))
        self._say_who_stands_by()
        with progress:
            try:
                code = self._loop(transport, control, recorder, progress)
            finally:
                self._stop_all(transport, recorder, code)
                if recorder is not None:  # the final evaluation is in: the last word
                    progress.finish(
                        recorder.env_steps,
                        recorder.updates,
                        recorder.recent_returns,
                        recorder.last_eval,
                    )
        return code

    def _stop_all(self, transport, recorder: Recorder | None, code: int) -> None:
        """FINISH (the budget was reached) or STOP to every process, the evaluator and owner
        last; what they report while leaving is recorded."""
        if self.leader:
            stop = Control(FINISH if code == EXIT_OK and self._budget_reached else STOP)
            for _ in range(3):
                transport.publish(Channel.CONTROL, stop)
        self.supervisor.stop_all(self.cfg.cluster.shutdown_timeout_s, later=STOP_LATER)
        if recorder is not None:
            _record(recorder, self._heartbeats.drain())
        transport.close()
        self.run_dir.event("node_stopped", node=self.node)

    def _loop(self, transport, control, recorder: Recorder | None, progress) -> int:
        while not self._stop:
            beats = self._heartbeats.drain()
            now = time.monotonic()
            self._liveness.observe(beats, now)
            self.watch.observe(beats, now)
            self._watch_progress(now)
            try:
                events = self.supervisor.kill_hung(partial(self._liveness.silent_for, now=now))
                for event in [*events, *self.supervisor.poll()]:
                    self.run_dir.event(event.kind, **event.fields)
            except CannotRun as exc:
                self.run_dir.event("cannot_run", reason=str(exc))
                print(f"pabal-launch: error: {exc}")
                return EXIT_BAD_INPUT if exc.bad_input else EXIT_FAILED
            if any(c.ends_run for c in control.drain()) and not self.leader:
                return EXIT_OK
            if recorder is not None:
                _record(recorder, beats)
                progress.update(
                    recorder.env_steps,
                    recorder.updates,
                    recorder.recent_returns,
                    recorder.last_eval,
                )
                if recorder.budget_reached():
                    self._budget_reached = True
                    self.run_dir.event("budget_reached", updates=recorder.updates)
                    return EXIT_OK
            time.sleep(POLL_S)
        return EXIT_INTERRUPTED if self.interrupted else EXIT_OK

    def _watch_progress(self, now: float) -> None:
        """Record a stall once (and act on it, by `cluster.on_stall`), and its end; a stall
        that comes back after its processes were restarted is another."""
        stall = self.watch.stall(now)
        if stall is not None and (self._stall is None or stall.since > self._stall.since):
            action = "warning only"
            if self.cfg.cluster.on_stall == "restart":
                names = self.supervisor.restart(stall.roles)
                action = (
                    f"restarting {', '.join(names)}" if names else "none of them runs on this node"
                )
            stalled_s = now - stall.since
            self.run_dir.event(
                "stalled", what=stall.what, where=stall.where, stalled_s=stalled_s, action=action
            )
            self._stall = stall
        elif self._stall is not None and self.watch.resumed(self._stall):
            self.run_dir.event("stall_over", what=self._stall.what)
            self._stall = None

    @property
    def interrupted(self) -> bool:
        """Stopped by Ctrl-C (SIGINT), as opposed to SIGTERM or the budget."""
        return self._stop is not None and self._stop.signum == signal.SIGINT


def _record(recorder: Recorder, beats: list[Heartbeat]) -> None:
    for hb in beats:
        recorder.observe(hb.role, hb.index, hb.counters)
    recorder.poll()
