"""Soak: kill -9 random processes of a running cluster, ten times, and print what it cost.

A small Pendulum cluster on loopback (2 actors, 1 buffer, 2 learners, the parameter owner and
the evaluator; tiny networks; a checkpoint every few updates) runs under `pabal-launch`. At
seeded random moments, each once every process is running again, one process picked at random
among actor/buffer/learner/owner/evaluator gets SIGKILL. For each kill the script measures the
time until a process with a new pid heartbeats for that role ("back") and until it reports
`running` (its role built). It checks that the owner's update counter never falls below the
last checkpoint, and that a restarted owner reports `resumed_from` equal to the checkpoint it
left. The run then goes on to its update budget; a table of figures is printed at the end.

    .venv/bin/python -m pabal.testing.soak [--kills 10] [--seed 0] [--updates 15000]

Exits 0 when every kill recovered within --limit seconds, the counter never went back, every
owner resumed from its checkpoint and the run reached its budget; 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from pabal.checkpoint import CheckpointError, load_latest
from pabal.messages import Heartbeat
from pabal.testing.configs import tiny_cluster
from pabal.testing.ports import free_port
from pabal.testing.processes import stop_launcher
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config

RUN = "soak"
ROLES = {"actor": 2, "buffer": 1, "learner": 2, "owner": 1, "evaluator": 1}
PROCS = [(role, i) for role, n in ROLES.items() for i in range(n)]


def cluster_config(root: Path, endpoint: str, updates: int, checkpoint_every: int) -> dict:
    return tiny_cluster(
        RUN,
        endpoint,
        updates,
        run={"dir": str(root), "checkpoint_interval_updates": checkpoint_every,
             "log_interval_updates": 500},
        # Actors keep pace with the learners instead of taking every core.
        buffer={"samples_per_insert": 1, "ratio_tolerance": 3200},
        topology={"actors": ROLES["actor"], "buffers": ROLES["buffer"],
                  "learners": ROLES["learner"]},
        eval={"interval_updates": 1000},
        # Ten kills may hit one process several times; the backoff doubles with each restart.
        cluster={"restart_backoff_s": 0.5, "max_restarts": 10},
    )  # fmt: skip


@dataclass
class Beat:
    at: float
    hb: Heartbeat


class Watcher:
    """Every heartbeat of the run, latest per process, plus the owner's update history."""

    def __init__(self, endpoint: str) -> None:
        conf = session_config("client", connect=[endpoint])
        self.transport = ZenohTransport(conf, run=RUN, sender="soak")
        self._sub = self.transport.subscribe_key(keys.all_heartbeats(RUN), Channel.HEARTBEAT)
        self.latest: dict[tuple[str, int], Beat] = {}
        self.history: list[Beat] = []  # every heartbeat, in arrival order
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.transport.wait(0.05)
            now = time.monotonic()
            with self._lock:
                for hb in self._sub.drain():
                    self.latest[(hb.role, hb.index)] = Beat(now, hb)
                    self.history.append(Beat(now, hb))

    def beat(self, proc: tuple[str, int]) -> Beat | None:
        with self._lock:
            return self.latest.get(proc)

    def get(self, proc: tuple[str, int]) -> Heartbeat | None:
        beat = self.beat(proc)
        return beat.hb if beat else None

    def beats(self, role: str | None = None) -> list[Beat]:
        with self._lock:
            return [b for b in self.history if role is None or b.hb.role == role]

    def all_running(self) -> bool:
        with self._lock:
            return all(p in self.latest and self.latest[p].hb.state == "running" for p in PROCS)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.transport.close()


@dataclass
class Kill:
    proc: tuple[str, int]
    pid: int
    at: float
    load: float  # 1-minute load average at the kill
    spawned_s: float | None = None  # the new process exists (restart backoff, supervisor)
    back_s: float | None = None  # first heartbeat of a new pid (+ interpreter start-up)
    running_s: float | None = None  # first `running` heartbeat of a new pid
    version_before: int | None = None  # the last weights version the killed owner sent
    checkpoint: int | None = None  # newest complete checkpoint once the owner was dead
    resumed_from: int | None = None
    problems: list[str] = field(default_factory=list)


def checkpoint_version(directory: Path) -> int | None:
    try:
        return int(load_latest(directory)["owner"]["version"])
    except CheckpointError:
        return None


def process_start(pid: int) -> float | None:
    """When `pid` started, in CLOCK_BOOTTIME seconds (/proc/<pid>/stat, field 22)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(fields[19]) / os.sysconf("SC_CLK_TCK")


def wait_gone(pid: int, timeout: float = 5.0) -> None:
    """Until `pid` is dead (a zombie counts: it no longer runs)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return
        if state in ("Z", "X"):
            return
        time.sleep(0.01)


def kill_one(watch: Watcher, proc: tuple[str, int], ckpt_dir: Path, timeout: float) -> Kill:
    hb = watch.get(proc)
    assert hb is not None
    owner = watch.get(("owner", 0))
    kill = Kill(proc=proc, pid=hb.pid, at=time.monotonic(), load=os.getloadavg()[0])
    boot_at = time.clock_gettime(time.CLOCK_BOOTTIME)
    os.kill(hb.pid, signal.SIGKILL)
    wait_gone(hb.pid)
    if proc[0] == "owner":
        kill.version_before = int(owner.counters.get("updates", 0)) if owner else None
        kill.checkpoint = checkpoint_version(ckpt_dir)
    deadline = kill.at + timeout
    while time.monotonic() < deadline and kill.running_s is None:
        beat = watch.beat(proc)
        if beat is not None and beat.hb.pid != kill.pid:
            if kill.back_s is None:
                kill.back_s = beat.at - kill.at
                started = process_start(beat.hb.pid)
                if started is not None:
                    kill.spawned_s = started - boot_at
            if beat.hb.state == "running":
                kill.running_s = beat.at - kill.at
                if proc[0] == "owner":
                    kill.resumed_from = int(beat.hb.counters.get("resumed_from", -1))
        time.sleep(0.02)
    if proc[0] == "owner" and kill.back_s is not None and kill.version_before is not None:
        # Every update is broadcast, so the newest version any other process held before
        # the new owner came up is the killed owner's version at its death.
        window = (kill.at, kill.at + kill.back_s)
        held = [
            int(b.hb.counters.get("weight_version", -1))
            for b in watch.beats()
            if b.hb.role != "owner" and window[0] < b.at <= window[1]
        ]
        kill.version_before = max([kill.version_before, *held])
    if kill.running_s is None:
        kill.problems.append(f"{proc[0]}:{proc[1]} not running again within {timeout:.0f} s")
    if proc[0] == "owner" and kill.resumed_from != (kill.checkpoint or 0):
        kill.problems.append(
            f"owner resumed from {kill.resumed_from}, its last checkpoint was {kill.checkpoint}"
        )
    return kill


def counter_problems(beats: list[Beat], kills: list[Kill]) -> list[str]:
    """The owner's updates never fall: not within one life, and a new life starts no lower
    than the checkpoint the previous one left."""
    left = {k.pid: k.checkpoint or 0 for k in kills if k.proc[0] == "owner"}
    found: list[str] = []
    last_pid, last = None, 0
    for beat in beats:
        if beat.hb.state == "starting":
            continue  # the role is not built yet, so there is no counter
        pid, updates = beat.hb.pid, int(beat.hb.counters.get("updates", 0))
        # A life killed here continues from its checkpoint; any other drop is a regression.
        if last_pid is not None and pid != last_pid and last_pid in left:
            floor = left[last_pid]
        else:
            floor = last
        if updates < floor:
            found.append(f"owner pid {pid}: updates {updates} below {floor}")
        last_pid, last = pid, updates
    return found


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def soak(args: argparse.Namespace, root: Path) -> int:
    rng = random.Random(args.seed)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = root / "cluster.yaml"
    cfg = cluster_config(root / "runs", endpoint, args.updates, args.checkpoint_every)
    config.write_text(yaml.safe_dump(cfg, sort_keys=False))
    run_dir = root / "runs" / RUN
    ckpt_dir = run_dir / "checkpoints"
    started = time.monotonic()
    with (root / "launch.out").open("w") as out:
        launcher = subprocess.Popen(
            [sys.executable, "-m", "pabal.cli.launch", str(config)],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    watch = Watcher(endpoint)
    kills: list[Kill] = []
    problems: list[str] = []
    try:
        for _ in range(args.kills):
            # Each kill hits a cluster that is whole again and has trained since the last one.
            deadline = time.monotonic() + 60
            mark = watch.get(("owner", 0))
            floor = int(mark.counters.get("updates", 0)) if mark else 0
            while time.monotonic() < deadline and launcher.poll() is None:
                owner = watch.get(("owner", 0))
                grew = owner is not None and owner.counters.get("updates", 0) > floor + 20
                if watch.all_running() and grew:
                    break
                time.sleep(0.1)
            else:
                if launcher.poll() is None:
                    problems.append("cluster not whole and training again before the next kill")
                else:
                    problems.append(f"the run ended after {len(kills)} of {args.kills} kills")
                break
            time.sleep(rng.uniform(args.min_gap, args.max_gap))
            role = rng.choice(list(ROLES))
            proc = (role, rng.randrange(ROLES[role]))
            kill = kill_one(watch, proc, ckpt_dir, timeout=30)
            kills.append(kill)
            print(
                f"kill {len(kills)}: {role}:{proc[1]} pid {kill.pid} at "
                f"{kill.at - started:.1f} s; back {fmt(kill.back_s)} s, "
                f"running {fmt(kill.running_s)} s",
                flush=True,
            )
            problems += kill.problems
        try:
            code = launcher.wait(timeout=args.timeout - (time.monotonic() - started))
        except subprocess.TimeoutExpired:
            launcher.send_signal(signal.SIGINT)
            code = launcher.wait(timeout=60)
            problems.append(f"the run did not reach its budget within {args.timeout:.0f} s")
    finally:
        watch.close()
        stop_launcher(launcher)  # interrupted: let the launcher stop its processes
    elapsed = time.monotonic() - started

    problems += counter_problems(watch.beats("owner"), kills)
    final = checkpoint_version(ckpt_dir) or 0
    log = (run_dir / "train.log").read_text() if (run_dir / "train.log").exists() else ""
    exits = sum("exited with -9" in line for line in log.splitlines())
    restarts = sum(" restarted (" in line for line in log.splitlines())
    if code != 0:
        problems.append(f"launcher exited with {code}")
    if final < args.updates:
        problems.append(f"final checkpoint at {final} updates, budget {args.updates}")
    slow = [k for k in kills if k.back_s is None or k.back_s > args.limit]
    if slow:
        problems.append(f"{len(slow)} kill(s) not back within {args.limit:.0f} s")

    rows = []
    for n, k in enumerate(kills, start=1):
        lost = None
        if k.version_before is not None and k.checkpoint is not None:
            lost = k.version_before - k.checkpoint
        rows.append(
            [
                str(n),
                f"{k.proc[0]}:{k.proc[1]}",
                f"{k.at - started:.1f}",
                f"{k.load:.1f}",
                fmt(k.spawned_s),
                fmt(k.back_s),
                fmt(k.running_s),
                "-" if k.checkpoint is None else str(k.checkpoint),
                "-" if k.resumed_from is None else str(k.resumed_from),
                "-" if lost is None else str(lost),
            ]
        )
    header = [
        "#",
        "killed",
        "at s",
        "load",
        "spawned s",
        "back s",
        "running s",
        "ckpt",
        "resumed",
        "lost",
    ]
    print()
    print(table(rows, header))
    back = [k.back_s for k in kills if k.back_s is not None]
    running = [k.running_s for k in kills if k.running_s is not None]
    lost_all = [int(r[-1]) for r in rows if r[-1] != "-"]
    print()
    print(f"kills: {len(kills)}; exits with -9 in train.log: {exits}; restarts: {restarts}")
    if back:
        print(
            f"back (new pid heartbeats): p50 {statistics.median(back):.2f} s, "
            f"p90 {percentile(back, 0.9):.2f} s, max {max(back):.2f} s"
        )
    if running:
        print(
            f"running (role built): p50 {statistics.median(running):.2f} s, "
            f"max {max(running):.2f} s"
        )
    print(
        f"updates lost per owner kill: {lost_all or 'no owner kill'} "
        "(last heartbeat before the kill - checkpoint)"
    )
    print(
        f"owner heartbeats checked: {len(watch.beats('owner'))}; counter went back: "
        f"{'yes' if any('below' in p for p in problems) else 'no'}"
    )
    print(
        f"final updates (checkpoint): {final} of {args.updates}; launcher exit {code}; "
        f"{elapsed:.0f} s"
    )
    print(f"ran to budget: {'yes' if code == 0 and final >= args.updates else 'no'}")
    for p in problems:
        print(f"problem: {p}")
    print(f"run directory: {run_dir}")
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--updates", type=int, default=12000)
    parser.add_argument("--checkpoint-every", type=int, default=50)
    parser.add_argument("--min-gap", type=float, default=1.0, help="s after recovery, at least")
    parser.add_argument("--max-gap", type=float, default=5.0, help="s after recovery, at most")
    parser.add_argument("--limit", type=float, default=5.0, help="recovery goal, s")
    parser.add_argument("--timeout", type=float, default=600.0, help="whole run, s")
    parser.add_argument("--out", type=Path, default=None, help="keep the run here")
    args = parser.parse_args(argv)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        return soak(args, args.out.resolve())
    with tempfile.TemporaryDirectory(prefix="pabal-soak-") as tmp:
        return soak(args, Path(tmp))


if __name__ == "__main__":
    sys.exit(main())
