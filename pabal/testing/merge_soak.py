"""An hour of faults on a real training, beside a clean run of the same config and budget.

Two merge-env trainings run at once, each a 2/1/1 cluster spread over three network namespaces
as separate hosts would be (pabal.testing.netns's layout: the leader, with the Zenoh router,
owner, evaluator, buffer and learner; one actor on each of two actor hosts), from
`configs/merge-2core.yaml` in cluster mode. One is left alone. The other gets a fault every 2-4
minutes, the kinds taken in turn from a seeded shuffle of:

- `kill`: SIGKILL of a random actor, buffer, learner, owner or evaluator;
- `stop`: SIGSTOP of one (the launcher must find it silent and replace it);
- `router`: SIGKILL of the Zenoh router;
- `link`: an actor host's veth link down for `--outage` seconds, then up again;
- `resume`: the newest checkpoint corrupted, every process of the run killed at once (a lost
  machine), and every node launched again with `--resume`.

A watcher in each leader namespace prints every heartbeat; the soak measures from them how long
each fault took to recover (the replaced process `running`; after a router kill or a link cut,
every process heard again), how many updates it cost (the owner's last version before it died
minus the checkpoint its successor resumed from), whether the owner's update counter ever went
back, and every process's RSS every 30 s. At the end it prints a table of faults, the
validation success of both runs at the evaluations they share, RSS growth per process, and
draws `soak.png` (validation success against updates; RSS against time).

    sudo .venv/bin/python -m pabal.testing.merge_soak --minutes 60 --updates 60000 \\
        --out runs/merge-soak

Exits 0 when every fault recovered within the heartbeat timeout + 5 s, no counter went back, no
checkpoint was lost, RSS grew by at most 50 MB in any process life and the faulted run's final
validation success lies within the clean run's spread; 1 otherwise; 77 when namespaces cannot be
made here.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pabal.bundled import find_config
from pabal.testing.damage import checkpoints, flip_byte
from pabal.testing.netns import EXIT_CANNOT_RUN, Namespaces, NetnsUnavailable, _ip
from pabal.testing.soak import checkpoint_version, table

CONFIG = find_config("merge-2core")
RUN = "merge-soak"
PORT = 7447
NODES = ("leader", "actor-host-b", "actor-host-c")  # namespace i runs NODES[i]
SUBNETS = {"faulted": "10.214.0", "clean": "10.215.0"}
PROCS = ("owner:0", "evaluator:0", "buffer:0", "learner:0", "actor:0", "actor:1")
FAULTS = ("kill", "stop", "router", "link", "resume")
RSS_INTERVAL_S = 30.0
# RSS growth counts from this long into a life: start-up and the first evaluation are over.
SETTLE_S = 300.0
RSS_GOAL_MB = 50.0


def soak_config(base: Path, subnet: str, updates: int, checkpoint_every: int) -> dict[str, Any]:
    """`base` in cluster mode: a 2/1/1 topology over three nodes, the router on the first."""
    cfg = yaml.safe_load(base.read_text())
    endpoint = f"tcp/{subnet}.1:{PORT}"
    cfg["mode"] = "cluster"
    run = cfg.setdefault("run", {})
    run.update(name=RUN, progress=False, keep_checkpoints=3)
    run["checkpoint_interval_updates"] = checkpoint_every
    run.pop("threads", None)
    cfg["topology"] = {"actors": 2, "buffers": 1, "learners": 1}
    cfg["budget"] = {"updates": updates}
    cfg["cluster"] = {
        "nodes": [
            {"name": NODES[0], "roles": ["owner", "evaluator", "buffer:*", "learner:*"]},
            {"name": NODES[1], "roles": ["actor:0"]},
            {"name": NODES[2], "roles": ["actor:1"]},
        ],
        "listen": [endpoint],
        "connect": [endpoint],
    }
    return cfg


@dataclass
class Beat:
    t: float  # time.monotonic() when the watcher heard it (one clock for every namespace)
    proc: str
    pid: int
    state: str
    counters: dict[str, float]


class Run:
    """One training: its namespaces, node launchers and heartbeat watcher."""

    def __init__(self, name: str, out: Path, args: argparse.Namespace) -> None:
        self.name = name
        self.out = out / name
        self.out.mkdir(parents=True, exist_ok=True)
        self.ns = Namespaces(f"{name[:4]}{uuid.uuid4().hex[:4]}", subnet=SUBNETS[name])
        self.config = self.out / "cluster.yaml"
        self.cfg = soak_config(args.config, SUBNETS[name], args.updates, args.checkpoint_every)
        self.config.write_text(yaml.safe_dump(self.cfg, sort_keys=False))
        self.timeout_s = float(self.cfg["cluster"].get("heartbeat_timeout_s", 5.0))
        self.launchers: dict[str, subprocess.Popen] = {}
        self.beats: list[Beat] = []
        self.latest: dict[str, Beat] = {}
        self._lock = threading.Lock()
        self._watcher: subprocess.Popen | None = None

    @property
    def run_dir(self) -> Path:
        return self.out / NODES[0] / RUN

    @property
    def checkpoint_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    def start(self, resume: bool = False) -> None:
        """The leader, then (once its buffer runs, so no early transition is lost) the actor
        hosts; the watcher first of all, the first time."""
        if self._watcher is None:
            self._start_watcher()
        since = time.monotonic()
        self.launchers[NODES[0]] = self._launch(0, resume)
        deadline = since + 120
        while not self.running("buffer:0", since) and time.monotonic() < deadline:
            time.sleep(0.2)
        for i in (1, 2):
            self.launchers[NODES[i]] = self._launch(i, resume)

    def _launch(self, i: int, resume: bool) -> subprocess.Popen:
        node = NODES[i]
        argv = [sys.executable, "-m", "pabal.cli.launch", str(self.config), "--node", node]
        argv += ["--set", f"run.dir={self.out / node}", *(["--resume"] if resume else [])]
        with (self.out / f"{node}.out").open("a") as log:
            return subprocess.Popen(
                self.ns.exec_argv(i, argv),
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )

    def _start_watcher(self) -> None:
        argv = [sys.executable, "-m", "pabal.testing.merge_soak", "watch"]
        argv += ["--endpoint", self.cfg["cluster"]["connect"][0]]
        self._watcher = subprocess.Popen(
            self.ns.exec_argv(0, argv), stdout=subprocess.PIPE, text=True, bufsize=1
        )
        threading.Thread(target=self._read_watcher, daemon=True).start()

    def _read_watcher(self) -> None:
        assert self._watcher is not None and self._watcher.stdout is not None
        for line in self._watcher.stdout:
            beat = Beat(**json.loads(line))
            with self._lock:
                self.beats.append(beat)
                self.latest[beat.proc] = beat

    def beat(self, proc: str) -> Beat | None:
        with self._lock:
            return self.latest.get(proc)

    def running(self, proc: str, since: float, not_pid: int | None = None) -> Beat | None:
        """The latest heartbeat of `proc` if heard after `since`, `running`, from a pid other
        than `not_pid`."""
        beat = self.beat(proc)
        ok = beat and beat.t > since and beat.state == "running" and beat.pid != not_pid
        return beat if ok else None

    def counter(self, proc: str, name: str) -> int:
        beat = self.beat(proc)
        return int(beat.counters.get(name, 0)) if beat else 0

    def owner_beats(self) -> list[Beat]:
        with self._lock:
            return [b for b in self.beats if b.proc == "owner:0" and b.state != "starting"]

    def pids(self) -> dict[str, int]:
        """Every process of the run by name: the heartbeating ones and the router."""
        with self._lock:
            found = {proc: b.pid for proc, b in self.latest.items()}
        router = self.router_pid()
        return {**found, **({"router": router} if router else {})}

    def router_pid(self) -> int | None:
        for pid in self.ns_pids(0):
            with contextlib.suppress(OSError):
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                if b"pabal.runtime.router" in cmd:
                    return pid
        return None

    def ns_pids(self, i: int) -> list[int]:
        result = subprocess.run(
            ["ip", "netns", "pids", self.ns.names[i]], capture_output=True, text=True, check=False
        )
        return [int(p) for p in result.stdout.split()]

    def kill_all(self) -> None:
        """SIGKILL every process of the run in every namespace, the watcher excepted."""
        keep = self._watcher.pid if self._watcher else None
        for i in range(len(NODES)):
            for pid in self.ns_pids(i):
                if pid != keep:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
        for proc in self.launchers.values():
            proc.wait()

    def done(self) -> bool:
        return bool(self.launchers) and all(p.poll() is not None for p in self.launchers.values())

    def stop(self) -> None:
        """SIGINT the actor hosts, then the leader (it writes the final checkpoint)."""
        for node in (*NODES[1:], NODES[0]):
            proc = self.launchers.get(node)
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=60)

    def close(self) -> None:
        if self._watcher is not None:
            self._watcher.kill()
            self._watcher.wait()
        self.ns.destroy()


@dataclass
class Fault:
    kind: str
    target: str
    at: float  # s into the soak
    recovered_s: float | None = None  # the replaced process running, or every process heard
    training_s: float | None = None  # the owner updating again
    lost: int | None = None  # updates: the owner's last version - the checkpoint resumed from
    problems: list[str] = field(default_factory=list)


class Injector:
    """Injects one fault of a kind into a run and measures its recovery."""

    def __init__(self, run: Run, rng: random.Random, started: float, outage_s: float) -> None:
        self.run, self.rng, self.started, self.outage_s = run, rng, started, outage_s
        self.limit_s = run.timeout_s + 5.0
        self.wait_s = 6 * self.limit_s  # give up on a recovery after this long

    def inject(self, kind: str) -> Fault:
        return getattr(self, f"_{kind}")()

    def _fault(self, kind: str, target: str) -> Fault:
        return Fault(kind, target, round(time.monotonic() - self.started, 1))

    def _signal(self, kind: str, sig: signal.Signals) -> Fault:
        proc = self.rng.choice(PROCS)
        fault = self._fault(kind, proc)
        beat = self.run.beat(proc)
        assert beat is not None
        updates, at = self.run.counter("owner:0", "updates"), time.monotonic()
        os.kill(beat.pid, sig)
        back = self._until(lambda: self.run.running(proc, at, not_pid=beat.pid))
        if back is None:
            fault.problems.append(f"{proc} not running again within {self.wait_s:.0f} s")
            with contextlib.suppress(ProcessLookupError):
                os.kill(beat.pid, signal.SIGCONT)
            return fault
        fault.recovered_s = round(back.t - at, 2)
        if proc == "owner:0":
            self._resumed(fault, back, updates)
        self._training(fault, at)
        return fault

    def _kill(self) -> Fault:
        return self._signal("kill", signal.SIGKILL)

    def _stop(self) -> Fault:
        return self._signal("stop", signal.SIGSTOP)

    def _router(self) -> Fault:
        fault = self._fault("router", "router")
        pid = self.run.router_pid()
        if pid is None:
            fault.problems.append("no router process found")
            return fault
        at = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        self._every_process_heard(fault, at)
        self._training(fault, at)
        return fault

    def _link(self) -> Fault:
        host = self.rng.choice((1, 2))
        fault = self._fault("link", f"{NODES[host]} ({self.outage_s:.0f} s)")
        port = f"veth{host}"
        hub = self.run.ns.names[0]
        _ip("-n", hub, "link", "set", port, "down")
        time.sleep(self.outage_s)
        _ip("-n", hub, "link", "set", port, "up")
        self._every_process_heard(fault, time.monotonic())
        return fault

    def _resume(self) -> Fault:
        fault = self._fault("resume", "every process")
        directory = self.run.checkpoint_dir
        newest = checkpoints(directory)
        if len(newest) < 2:
            fault.problems.append("fewer than two checkpoints to corrupt one of")
            return fault
        flip_byte(newest[0])
        self.run.kill_all()
        updates = max((b.counters.get("updates", 0) for b in self.run.owner_beats()), default=0)
        valid = checkpoint_version(directory)
        at = time.monotonic()
        self.run.start(resume=True)
        back = self._until(lambda: self.run.running("owner:0", at))
        if back is None:
            fault.problems.append(f"owner not running within {self.wait_s:.0f} s of --resume")
            return fault
        fault.recovered_s = round(back.t - at, 2)
        self._resumed(fault, back, int(updates), valid)
        self._training(fault, at)
        return fault

    def _resumed(self, fault: Fault, back: Beat, updates: int, valid: int | None = None) -> None:
        """Checks that the new owner resumed from the newest valid checkpoint."""
        if valid is None:
            valid = checkpoint_version(self.run.checkpoint_dir)
        resumed = int(back.counters.get("resumed_from", -1))
        fault.lost = updates - resumed
        if resumed != (valid or 0):
            fault.problems.append(f"owner resumed from {resumed}, newest valid is {valid}")

    def _every_process_heard(self, fault: Fault, at: float) -> None:
        heard = self._until(lambda: all(self.run.running(p, at) for p in PROCS) or None)
        if heard is None:
            fault.problems.append(f"not every process heard within {self.wait_s:.0f} s")
        else:
            fault.recovered_s = round(time.monotonic() - at, 2)

    def _training(self, fault: Fault, at: float) -> None:
        floor = self.run.counter("owner:0", "updates")
        grew = self._until(lambda: self.run.counter("owner:0", "updates") > floor or None, 300)
        if grew is None:
            fault.problems.append("the owner did not update again within 300 s")
        else:
            fault.training_s = round(time.monotonic() - at, 2)

    def _until(self, check: Any, timeout: float | None = None) -> Any:
        deadline = time.monotonic() + (timeout or self.wait_s)
        while time.monotonic() < deadline:
            found = check()
            if found:
                return found
            time.sleep(0.05)
        return None


@dataclass
class RssSample:
    t: float  # s into the soak
    run: str
    proc: str
    pid: int
    mb: float


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def sample_rss(runs: list[Run], started: float, samples: list[RssSample]) -> None:
    now = round(time.monotonic() - started, 1)
    for run in runs:
        for proc, pid in run.pids().items():
            mb = rss_mb(pid)
            if mb is not None:
                samples.append(RssSample(now, run.name, proc, pid, round(mb, 1)))


def rss_growth(samples: list[RssSample]) -> dict[tuple[str, str], tuple[float, float, float]]:
    """(run, process) -> (MB settled, MB last, growth) over its longest life, from SETTLE_S
    into that life on."""
    lives: dict[tuple[str, str, int], list[RssSample]] = {}
    for s in samples:
        lives.setdefault((s.run, s.proc, s.pid), []).append(s)
    best: dict[tuple[str, str], tuple[float, float, float, float]] = {}
    for (run, proc, _), life in lives.items():
        settled = [s for s in life if s.t - life[0].t >= SETTLE_S]
        if len(settled) < 2:
            continue
        span = settled[-1].t - settled[0].t
        if span > best.get((run, proc), (0, 0, 0, -1))[3]:
            first, last = settled[0].mb, settled[-1].mb
            best[(run, proc)] = (first, last, round(last - first, 1), span)
    return {k: v[:3] for k, v in best.items()}


def counter_went_back(beats: list[Beat]) -> list[str]:
    """The owner's updates never fall within one life (a new life starts from its checkpoint,
    which the faults check)."""
    found: list[str] = []
    last: dict[int, int] = {}
    for b in beats:
        updates = int(b.counters.get("updates", 0))
        if updates < last.get(b.pid, 0):
            found.append(f"owner pid {b.pid}: updates {updates} after {last[b.pid]}")
        last[b.pid] = updates
    return found


def evaluations(run: Run) -> dict[int, float]:
    """updates -> validation success rate, from the leader's metrics.csv."""
    import csv

    path = run.run_dir / "metrics.csv"
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["name"] == "eval/success_rate"]
    return {int(r["updates"]): float(r["value"]) for r in rows}


def plot(out: Path, evals: dict[str, dict[int, float]], samples: list[RssSample],
         faults: list[Fault]) -> Path:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    for name, series in evals.items():
        xs = sorted(series)
        left.plot(xs, [series[x] for x in xs], marker="o", label=name)
    left.set(xlabel="updates", ylabel="validation success (50 scenes)", ylim=(0, 1.02))
    left.legend()
    for key in sorted({(s.run, s.proc) for s in samples}):
        pts = [s for s in samples if (s.run, s.proc) == key]
        right.plot([s.t / 60 for s in pts], [s.mb for s in pts], label=f"{key[0]} {key[1]}",
                   linestyle="-" if key[0] == "faulted" else ":")  # fmt: skip
    for f in faults:
        right.axvline(f.at / 60, color="grey", alpha=0.3)
    right.set(xlabel="minutes (grey: faults)", ylabel="RSS, MB")
    right.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path = out / "soak.png"
    fig.savefig(path, dpi=110)
    return path


def soak(args: argparse.Namespace) -> int:
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    runs = [Run(name, out, args) for name in ("faulted", "clean")]
    faulted = runs[0]
    started = time.monotonic()
    faults: list[Fault] = []
    samples: list[RssSample] = []
    try:
        for run in runs:
            run.ns.create()
        for run in runs:
            run.start()
        faults = inject_faults(faulted, runs, rng, started, args, samples)
        wait_for_budget(runs, started, args, samples)
    finally:
        for run in runs:
            run.stop()
            run.kill_all()
            run.close()
    return report(out, runs, faults, samples, time.monotonic() - started)


def inject_faults(faulted: Run, runs: list[Run], rng: random.Random, started: float,
                  args: argparse.Namespace, samples: list[RssSample]) -> list[Fault]:  # fmt: skip
    """A fault every `--min-gap` to `--max-gap` s for `--minutes`, the kinds in turn."""
    injector = Injector(faulted, rng, started, args.outage)
    kinds: list[str] = []
    faults: list[Fault] = []
    end = started + 60 * args.minutes
    next_rss = time.monotonic()
    while time.monotonic() < end and not faulted.done():
        at = time.monotonic() + rng.uniform(args.min_gap, args.max_gap)
        while time.monotonic() < min(at, end) and not faulted.done():
            if time.monotonic() >= next_rss:
                sample_rss(runs, started, samples)
                next_rss += RSS_INTERVAL_S
            time.sleep(0.5)
        if time.monotonic() >= end or faulted.done():
            break
        if not kinds:
            kinds = rng.sample(args.kinds, len(args.kinds))
        fault = injector.inject(kinds.pop())
        faults.append(fault)
        print(json.dumps({"fault": len(faults), **asdict(fault)}), flush=True)
    return faults


def wait_for_budget(runs: list[Run], started: float, args: argparse.Namespace,
                    samples: list[RssSample]) -> None:  # fmt: skip
    deadline = started + 60 * (args.minutes + args.grace)
    next_rss = time.monotonic()
    while not all(run.done() for run in runs) and time.monotonic() < deadline:
        if time.monotonic() >= next_rss:
            sample_rss(runs, started, samples)
            next_rss += RSS_INTERVAL_S
        time.sleep(1.0)


def report(out: Path, runs: list[Run], faults: list[Fault], samples: list[RssSample],
           seconds: float) -> int:  # fmt: skip
    faulted = runs[0]
    limit = faulted.timeout_s + 5.0
    problems = [f"fault {n} ({f.kind}): {p}" for n, f in enumerate(faults, 1) for p in f.problems]
    problems += [
        f"fault {n} ({f.kind}): recovered in {f.recovered_s} s, goal {limit:.0f} s"
        for n, f in enumerate(faults, 1)
        if f.recovered_s is not None and f.recovered_s > limit
    ]
    problems += counter_went_back(faulted.owner_beats())
    rows = [
        [str(n), f.kind, f.target, f"{f.at:.0f}", str(f.recovered_s), str(f.training_s),
         "-" if f.lost is None else str(f.lost)]
        for n, f in enumerate(faults, 1)
    ]  # fmt: skip
    print(table(rows, ["#", "fault", "target", "at s", "recovered s", "training s", "lost"]))
    evals = {run.name: evaluations(run) for run in runs}
    problems += success_problems(evals)
    growth = rss_growth(samples)
    rows = [[r, p, f"{a:.0f}", f"{b:.0f}", f"{g:+.1f}"] for (r, p), (a, b, g) in growth.items()]
    print(table(sorted(rows), ["run", "process", "MB settled", "MB last", "growth"]))
    problems += [
        f"{r} {p}: RSS grew {g:.1f} MB" for (r, p), (_, _, g) in growth.items() if g > RSS_GOAL_MB
    ]
    for run in runs:
        final = checkpoint_version(run.checkpoint_dir)
        print(f"{run.name}: final checkpoint {final}; evaluations {evals[run.name]}")
    figure = plot(out, evals, samples, faults)
    print(f"soak: {seconds / 60:.1f} min, {len(faults)} faults; plot {figure}")
    (out / "report.json").write_text(json.dumps({
        "faults": [asdict(f) for f in faults], "evaluations": evals,
        "rss": [asdict(s) for s in samples], "problems": problems, "seconds": seconds,
    }, indent=1))  # fmt: skip
    for p in problems:
        print(f"problem: {p}")
    return 1 if problems else 0


def success_problems(evals: dict[str, dict[int, float]]) -> list[str]:
    """The faulted run's last evaluation both runs reached must lie within the clean run's
    spread: the range of its last three evaluations up to that point."""
    shared = sorted(set(evals["faulted"]) & set(evals["clean"]))
    if not shared:
        return ["no evaluation both runs reached"]
    at = shared[-1]
    spread = [evals["clean"][u] for u in sorted(evals["clean"]) if u <= at][-3:]
    got = evals["faulted"][at]
    print(f"validation success at {at} updates: faulted {got:.0%}, clean {evals['clean'][at]:.0%}"
          f" (clean's last three: {', '.join(f'{s:.0%}' for s in spread)})")  # fmt: skip
    if got < min(spread):
        return [f"faulted {got:.0%} at {at} updates, below the clean run's {min(spread):.0%}"]
    return []


def watch(endpoint: str) -> None:
    """Print every heartbeat of the run as a JSON line, with the time it was heard."""
    from pabal.transport import keys
    from pabal.transport.base import Channel
    from pabal.transport.zenoh_transport import ZenohTransport, session_config

    transport = ZenohTransport(
        session_config("client", connect=[endpoint]), run=RUN, sender="soak-watcher"
    )
    sub = transport.subscribe_key(keys.all_heartbeats(RUN), Channel.HEARTBEAT)
    with contextlib.suppress(BrokenPipeError, KeyboardInterrupt):
        while True:
            transport.wait(0.05)
            now = time.monotonic()
            for hb in sub.drain():
                beat = Beat(now, f"{hb.role}:{hb.index}", hb.pid, hb.state, hb.counters)
                print(json.dumps(asdict(beat)), flush=True)


def _kinds(text: str) -> tuple[str, ...]:
    kinds = tuple(text.split(","))
    unknown = [k for k in kinds if k not in FAULTS]
    if unknown:
        raise argparse.ArgumentTypeError(f"{', '.join(unknown)}: not one of {', '.join(FAULTS)}")
    return kinds


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["watch"]:
        parser = argparse.ArgumentParser(prog="merge_soak watch")
        parser.add_argument("--endpoint", required=True)
        watch(parser.parse_args(argv[1:]).endpoint)
        return 0
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--minutes", type=float, default=60.0, help="faults for this long")
    parser.add_argument("--updates", type=int, default=60000, help="both runs' budget")
    parser.add_argument("--grace", type=float, default=30.0, help="min after, to reach it")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--min-gap", type=float, default=120.0, help="s between faults, least")
    parser.add_argument("--max-gap", type=float, default=240.0, help="s between faults, most")
    parser.add_argument("--outage", type=float, default=15.0, help="s a cut link stays down")
    parser.add_argument("--checkpoint-every", type=int, default=2000, help="updates")
    parser.add_argument("--kinds", type=_kinds, default=FAULTS, help="e.g. kill,router")
    parser.add_argument("--config", type=Path, default=CONFIG, help="the training to soak")
    parser.add_argument("--out", type=Path, default=Path("runs/merge-soak"))
    args = parser.parse_args(argv)
    try:
        return soak(args)
    except NetnsUnavailable as exc:
        print(f"merge_soak: cannot run here: {exc}", file=sys.stderr)
        return EXIT_CANNOT_RUN


if __name__ == "__main__":
    sys.exit(main())
