"""A PABAL cluster across three network namespaces, linked only by veth pairs and a bridge.

Namespace A holds a bridge at 10.213.0.1/24 and runs the leader node: the Zenoh router
(listening on that address only), the parameter owner, the evaluator, a buffer and a learner.
Namespaces B (10.213.0.2) and C (10.213.0.3) each run one actor. Every process, the leader's
own included, connects to tcp/10.213.0.1:7447, so all of the run's traffic crosses the veth
links and stays inside the three namespaces. There is one cluster file; each node runs
`pabal-launch FILE --node NAME` in its own namespace with its own run directory, as separate
hosts would. A probe in namespace A reads the heartbeats and the actors' transition messages.

With --tls every process and the router authenticate one another with certificates from
deploy/make-certs.sh over tls/ endpoints, and a fourth namespace (10.213.0.4) holds a stranger
that tries to join with a certificate from another CA, with none, and without TLS.

Needs root and iproute2 (and openssl for --tls). Prints what the run showed; exits 0 when
weights advanced, transitions from both actor namespaces reached the buffer and no stranger got
in, 1 when not, 77 when it cannot run.

    sudo .venv/bin/python -m pabal.testing.netns [--updates 300] [--tls] [--out runs/netns-demo]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pabal.testing.configs import tiny_cluster

SUBNET = "10.213.0"
PORT = 7447
LEADER, ACTOR_NODES = "learner-host", ("actor-host-b", "actor-host-c")
NODES = (LEADER, *ACTOR_NODES)  # namespace i runs NODES[i]
RUN_NAME = "netns"
EXIT_CANNOT_RUN = 77
PROBE_INTERVAL_S = 0.5
# Each way in is given this long (a member's certificate, longer: it gets in at once).
REFUSAL_TIMEOUT_MS, MEMBER_TIMEOUT_MS = 1500, 10_000
# How the stranger tries to join (each must be refused), then with an actor's certificate (let
# in, which shows that the router was listening all along, but allowed to send only what an
# actor sends).
JOIN_ATTEMPTS = (
    "a certificate from another CA",
    "no certificate",
    "no TLS",
    "an actor's certificate",
)
# What the actor's certificate tries to send: channels only the owner and launcher send.
FORGED = ("control", "policy", "weights")
MEMBER = JOIN_ATTEMPTS[-1]
UNBOUNDED_UPDATES = 10**9
EXIT_INTERRUPTED = 130  # pabal-launch after SIGINT, with a final checkpoint
MAKE_CERTS = Path(__file__).resolve().parents[2] / "deploy" / "make-certs.sh"


class NetnsUnavailable(Exception):
    """This machine cannot run the demo (no root, iproute2, kernel support, or for TLS openssl)."""


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise subprocess.CalledProcessError(
            result.returncode, ["ip", *args], result.stdout, result.stderr
        )


class Namespaces:
    """Fresh namespaces (three unless told): a bridge in the first, a veth pair from it to each
    other one."""

    def __init__(self, tag: str, count: int = 3, subnet: str = SUBNET) -> None:
        self.names = [f"pabal-{tag}-{chr(ord('a') + i)}" for i in range(count)]
        self.subnet = subnet  # the first three octets; namespace i gets .i+1
        self.created: list[str] = []

    def address(self, i: int) -> str:
        return f"{self.subnet}.{i + 1}"

    def create(self) -> None:
        if os.geteuid() != 0:
            raise NetnsUnavailable("needs root to create network namespaces (ip netns add)")
        if shutil.which("ip") is None:
            raise NetnsUnavailable("needs iproute2: the `ip` command is not installed")
        try:
            for name in self.names:
                _ip("netns", "add", name)
                self.created.append(name)
                _ip("-n", name, "link", "set", "lo", "up")
        except subprocess.CalledProcessError as exc:
            self.destroy()
            raise NetnsUnavailable(f"`ip netns add` failed: {exc.stderr.strip()}") from None
        hub = self.names[0]
        try:
            _ip("-n", hub, "link", "add", "br0", "type", "bridge")
            _ip("-n", hub, "addr", "add", f"{self.address(0)}/24", "dev", "br0")
            _ip("-n", hub, "link", "set", "br0", "up")
            for i, name in enumerate(self.names[1:], start=1):
                port = f"veth{i}"
                _ip("-n", hub, "link", "add", port, "type", "veth", "peer", "eth0", "netns", name)
                _ip("-n", hub, "link", "set", port, "master", "br0", "up")
                _ip("-n", name, "addr", "add", f"{self.address(i)}/24", "dev", "eth0")
                _ip("-n", name, "link", "set", "eth0", "up")
        except subprocess.CalledProcessError as exc:
            self.destroy()
            raise NetnsUnavailable(f"cannot wire the namespaces: {exc.stderr.strip()}") from None

    def exec_argv(self, i: int, argv: list[str]) -> list[str]:
        # `ip netns exec` execs the command, so the child's pid is the command's own pid.
        return ["ip", "netns", "exec", self.names[i], *argv]

    def holding(self, pid: int) -> str | None:
        """Which of these namespaces process `pid` is in (None: another one, or gone)."""
        try:
            inode = os.stat(f"/proc/{pid}/ns/net").st_ino
        except OSError:
            return None
        for name in self.names:
            with contextlib.suppress(OSError):
                if os.stat(f"/run/netns/{name}").st_ino == inode:
                    return name
        return None

    def destroy(self) -> None:
        """Kill what still runs inside the namespaces (all started here), then delete them."""
        for name in self.created:
            pids = subprocess.run(
                ["ip", "netns", "pids", name], capture_output=True, text=True, check=False
            ).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
        for name in self.created:
            with contextlib.suppress(subprocess.CalledProcessError):
                _ip("netns", "del", name)
        self.created = []


def tls_files(certs: Path) -> dict[str, str]:
    """The `cluster.tls` section for a directory written by deploy/make-certs.sh."""
    return {
        "ca": str(certs / "ca.pem"),
        "cert": str(certs / "{role}.pem"),
        "key": str(certs / "{role}.key"),
    }


def make_certs(out: Path) -> Path:
    """A CA and a certificate per identity valid for the leader's address, in `out`."""
    if shutil.which("openssl") is None:
        raise NetnsUnavailable("--tls needs openssl to make certificates")
    subprocess.run([str(MAKE_CERTS), str(out), f"{SUBNET}.1"], check=True, capture_output=True)
    return out


def cluster_config(updates: int, tls: Path | None = None) -> dict[str, Any]:
    """Pendulum with tiny networks: 1 buffer and 1 learner on the leader, 1 actor per other node;
    over mutual TLS with the certificates in `tls`, when given."""
    endpoint = f"{'tls' if tls else 'tcp'}/{SUBNET}.1:{PORT}"
    return tiny_cluster(
        RUN_NAME,
        endpoint,
        updates,
        # 32 inserts per update of batch 32, at most 3,200 ahead: actors keep pace with the
        # learner instead of taking the cores, and the ratio lets both of them resume after the
        # first burst (a tighter one leaves the run to whichever actor was first).
        buffer={"min_fill": 200, "samples_per_insert": 1, "ratio_tolerance": 3200},
        topology={"actors": 2},
        cluster={
            "nodes": [
                {"name": LEADER, "roles": ["owner", "evaluator", "buffer:*", "learner:*"]},
                {"name": ACTOR_NODES[0], "roles": ["actor:0"]},
                {"name": ACTOR_NODES[1], "roles": ["actor:1"]},
            ],
            "connect": [endpoint],
            "restart_backoff_s": 0.5,
            "shutdown_timeout_s": 20,
            **({"tls": tls_files(tls)} if tls else {}),
        },
    )


@dataclass
class Report:
    """What the run showed, from the probe's snapshots and each node's exit."""

    namespaces: list[str] = field(default_factory=list)
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    stopped: bool = False  # the demo stopped the run (Ctrl-C's exit code) instead of its budget
    signalled: set[str] = field(default_factory=set)  # nodes sent SIGINT
    snapshots: list[dict[str, Any]] = field(default_factory=list)
    # role:index -> the namespace its process ran in, as seen from /proc.
    placed: dict[str, str | None] = field(default_factory=dict)
    checkpoint_version: int | None = None
    seconds: float = 0.0
    tls: bool = False
    # With TLS: each way a stranger tried to join -> "joined" or why it was refused.
    strangers: dict[str, str] = field(default_factory=dict)

    def series(self, proc: str, counter: str) -> list[float]:
        return [
            s["beats"][proc]["counters"][counter]
            for s in self.snapshots
            if counter in s["beats"].get(proc, {}).get("counters", {})
        ]

    def transitions(self, kind: str = "transitions") -> dict[str, int]:
        """By sending actor: every transition on the buffer's key ("transitions"), or those
        routed while the buffer was subscribed ("delivered"); the last snapshot's totals."""
        return self.snapshots[-1][kind] if self.snapshots else {}

    def final(self, proc: str, counter: str) -> int:
        """The last value of a counter the probe saw (0 if never)."""
        values = self.series(proc, counter)
        return int(values[-1]) if values else 0

    def problems(self, updates: int) -> list[str]:
        """Everything that contradicts `weights advanced and transitions arrived`."""
        found = [
            f"{node} exited with {code}"
            for node, code in self.exit_codes.items()
            if code != (EXIT_INTERRUPTED if self.stopped else 0)
        ]
        expected = {"owner:0": 0, "buffer:0": 0, "learner:0": 0, "actor:0": 1, "actor:1": 2}
        for proc, i in expected.items():
            want = self.namespaces[i]
            if self.placed.get(proc) != want:
                found.append(f"{proc} ran in {self.placed.get(proc)}, not {want}")
        for proc, counter in [
            ("owner:0", "updates"),
            ("buffer:0", "inserted"),
            ("actor:0", "weight_version"),
            ("actor:1", "weight_version"),
            ("actor:0", "env_steps"),
            ("actor:1", "env_steps"),
        ]:
            values = self.series(proc, counter)
            if len(values) < 2 or values[-1] <= values[0]:
                found.append(f"{proc} {counter} did not grow: {values[:1]}..{values[-1:]}")
        # Each transition is one env step, so a buffer that stored more than either actor
        # stepped holds transitions from both; it cannot hold more than both stepped.
        stored = self.final("buffer:0", "inserted")
        steps = [self.final(f"actor:{i}", "env_steps") for i in (0, 1)]
        if not max(steps) < stored <= sum(steps):
            found.append(f"buffer stored {stored:,} transitions; the actors stepped {steps}")
        delivered = self.transitions("delivered")
        for actor in ("0", "1"):
            if delivered.get(actor, 0) <= 0:
                found.append(f"no transitions from actor {actor} while the buffer listened")
        if self.checkpoint_version is None or self.checkpoint_version < updates:
            found.append(f"final checkpoint at version {self.checkpoint_version}, not {updates}")
        return found + self._stranger_problems()

    def _stranger_problems(self) -> list[str]:
        if not self.tls:
            return []
        found = [
            f"a stranger with {how}: {outcome}"
            for how, outcome in self.strangers.items()
            if (outcome == "joined") != (how == MEMBER)
        ]
        if len(self.strangers) < len(JOIN_ATTEMPTS):
            found.append(f"only {len(self.strangers)} of the stranger's attempts reported")
        beats = self.snapshots[-1]["beats"] if self.snapshots else {}
        for proc, beat in beats.items():  # a stranger's message that got in would count here
            rejected = sum(v for k, v in beat["counters"].items() if k.startswith("rejected/"))
            if rejected:
                found.append(f"{proc} rejected {rejected:.0f} messages")
        return found

    def summary(self) -> str:
        def placed(proc: str) -> str:
            return f"{proc} in {self.placed.get(proc)}"

        sent, delivered = self.transitions(), self.transitions("delivered")
        lines = [
            f"{len(self.snapshots)} probe snapshots over {self.seconds:.1f} s",
            f"{placed('owner:0')}: updates {self.final('owner:0', 'updates'):,}, "
            f"final checkpoint version {self.checkpoint_version}",
            f"{placed('learner:0')}: updates {self.final('learner:0', 'updates'):,}, "
            f"weight version {self.final('learner:0', 'weight_version'):,}",
            f"{placed('buffer:0')}: inserted {self.final('buffer:0', 'inserted'):,}",
        ]
        for i in (0, 1):
            proc = f"actor:{i}"
            lines.append(
                f"{placed(proc)}: env steps {self.final(proc, 'env_steps'):,}, weight version "
                f"{self.final(proc, 'weight_version'):,}, transitions on the wire "
                f"{sent.get(str(i), 0):,} ({delivered.get(str(i), 0):,} while the buffer listened)"
            )
        lines += [f"stranger with {how}: {outcome}" for how, outcome in self.strangers.items()]
        lines.append(f"exit codes: {self.exit_codes}")
        return "\n".join(lines)


def _start_node(ns: Namespaces, i: int, config: Path, out: Path) -> subprocess.Popen:
    """`pabal-launch FILE --node NODES[i]` in namespace i, with that node's own run directory."""
    node = NODES[i]
    argv = [sys.executable, "-m", "pabal.cli.launch", str(config), "--node", node]
    argv += ["--set", f"run.dir={out / node}"]
    with (out / f"{node}.out").open("w") as log:
        return subprocess.Popen(
            ns.exec_argv(i, argv), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )


def _start_stranger(ns: Namespaces, certs: Path, rogue: Path) -> subprocess.Popen:
    """The stranger, in the last namespace, which no node of the cluster uses."""
    argv = [sys.executable, "-m", "pabal.testing.netns", "stranger"]
    argv += ["--address", f"{ns.address(0)}:{PORT}", "--certs", str(certs), "--rogue", str(rogue)]
    return subprocess.Popen(
        ns.exec_argv(len(ns.names) - 1, argv), stdout=subprocess.PIPE, text=True
    )


def run_demo(
    out: Path, updates: int = 300, timeout_s: float = 120.0, tag: str = "", tls: bool = False
) -> Report:
    """Create the namespaces, run the cluster to its budget, probe it, and clean up. With
    `tls`, over mutual TLS, with a stranger in a fourth namespace trying to join.

    Raises NetnsUnavailable when namespaces cannot be made here.
    """
    ns = Namespaces(tag or uuid.uuid4().hex[:8], count=len(NODES) + (1 if tls else 0))
    out.mkdir(parents=True, exist_ok=True)
    config = out / "cluster.yaml"
    report = Report(namespaces=ns.names, tls=tls)
    launchers: dict[str, subprocess.Popen] = {}
    probe: subprocess.Popen | None = None
    stranger: subprocess.Popen | None = None
    ns.create()
    started = time.monotonic()
    try:
        certs = make_certs(out / "certs") if tls else None
        rogue = make_certs(out / "rogue-certs") if tls else None
        # With TLS the run must outlast the stranger's attempts (the last, with a member's
        # certificate, shows the router was listening): it gets no budget of its own, and the
        # demo stops it once the stranger is done and the owner has made `updates` updates.
        cfg = cluster_config(updates if not tls else UNBOUNDED_UPDATES, certs)
        config.write_text(yaml.safe_dump(cfg, sort_keys=False))
        launchers[LEADER] = _start_node(ns, 0, config, out)
        probe_argv = [sys.executable, "-m", "pabal.testing.netns", "probe"]
        probe_argv += ["--endpoint", cfg["cluster"]["connect"][0], "--seconds", str(timeout_s)]
        probe_argv += ["--certs", str(certs)] if certs else []
        probe = subprocess.Popen(
            ns.exec_argv(0, probe_argv), stdout=subprocess.PIPE, text=True, bufsize=1
        )
        assert probe.stdout is not None
        for line in probe.stdout:
            snapshot = json.loads(line)
            report.snapshots.append(snapshot)
            for proc, beat in snapshot["beats"].items():
                if report.placed.get(proc) is None and beat["state"] == "running":
                    report.placed[proc] = ns.holding(beat["pid"])
            # Leader first, as on real hosts; the actor hosts start once the buffer is up,
            # because transitions published while no buffer subscribes are lost.
            if len(launchers) == 1 and _running(snapshot["beats"], "buffer:0"):
                for i, node in enumerate(ACTOR_NODES, start=1):
                    launchers[node] = _start_node(ns, i, config, out)
            # The stranger comes once every process runs, so that all would hear it if let in.
            actors_up = all(_running(snapshot["beats"], f"actor:{i}") for i in (0, 1))
            if certs is not None and rogue is not None and stranger is None and actors_up:
                stranger = _start_stranger(ns, certs, rogue)
            stranger_done = stranger is not None and stranger.poll() is not None
            if stranger_done and report.final("owner:0", "updates") >= updates:
                _stop_in_order(launchers, report)
            if all(p.poll() is not None for p in launchers.values()):
                break
            if time.monotonic() - started > timeout_s:
                break
        deadline = started + timeout_s
        report.exit_codes = dict.fromkeys(NODES)
        for node, proc in launchers.items():
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=10)
            report.exit_codes[node] = proc.poll()
        if stranger is not None:
            lines = stranger.communicate(timeout=60)[0].splitlines()
            report.strangers = {a["attempt"]: a["outcome"] for a in map(json.loads, lines)}
    finally:
        for proc in [*launchers.values(), *(p for p in (probe, stranger) if p is not None)]:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if probe is not None and probe.stdout is not None:
            probe.stdout.close()
        ns.destroy()
        report.seconds = time.monotonic() - started
    report.checkpoint_version = _final_checkpoint(out / LEADER / RUN_NAME / "checkpoints")
    return report


def _stop_in_order(launchers: dict[str, subprocess.Popen], report: Report) -> None:
    """SIGINT the actor nodes, then, once they are gone, the leader (which writes the final
    checkpoint); called on every probe snapshot until all have exited, signalling each once."""
    report.stopped = True
    actors = [node for node in launchers if node != LEADER]
    alive = [node for node in actors if launchers[node].poll() is None]
    for node in alive or [LEADER]:
        if node not in report.signalled:
            launchers[node].send_signal(signal.SIGINT)
            report.signalled.add(node)


def _running(beats: dict[str, dict[str, Any]], proc: str) -> bool:
    """Past start-up: a process says `starting` before its role (and its subscriptions) exist."""
    return beats.get(proc, {}).get("state") == "running"


def _final_checkpoint(directory: Path) -> int | None:
    from pabal.checkpoint import CheckpointError, load_latest

    try:
        return int(load_latest(directory)["owner"]["version"])
    except CheckpointError:
        return None


def _client_tls(ca: Path, certs: Path | None, identity: str = "monitor") -> dict[str, Any]:
    """Zenoh's TLS settings for a client that trusts `ca` and shows `identity`'s certificate
    from `certs`."""
    if certs is None:
        return {"root_ca_certificate": str(ca)}
    return {
        "root_ca_certificate": str(ca),
        "enable_mtls": True,
        "connect_certificate": str(certs / f"{identity}.pem"),
        "connect_private_key": str(certs / f"{identity}.key"),
    }


def stranger(address: str, certs: Path, rogue: Path) -> None:
    """Try to join the run in each of JOIN_ATTEMPTS' ways; print one JSON line per attempt.
    A stranger let in publishes garbage on FORGED's keys, where any process that heard it would
    count it as rejected."""
    import zenoh

    from pabal.transport import keys
    from pabal.transport.base import Channel
    from pabal.transport.channels import CHANNELS
    from pabal.transport.zenoh_transport import session_config

    ca = certs / "ca.pem"  # the cluster's CA certificate is public; its key is not
    ways = [
        (f"tls/{address}", _client_tls(ca, rogue)),
        (f"tls/{address}", _client_tls(ca, None)),
        (f"tcp/{address}", None),
        (f"tls/{address}", _client_tls(ca, certs, "actor")),
    ]
    for attempt, (endpoint, tls) in zip(JOIN_ATTEMPTS, ways, strict=True):
        timeout_ms = MEMBER_TIMEOUT_MS if attempt == MEMBER else REFUSAL_TIMEOUT_MS
        conf = session_config("client", [endpoint], connect_timeout_ms=timeout_ms, tls=tls)
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            outcome = f"refused ({str(exc).split(' at ')[0]})"
        else:
            time.sleep(1.0)  # the router has the session's declarations
            for name in FORGED:
                channel = Channel(name)
                index = 0 if CHANNELS[channel].addressed else None
                session.put(keys.key(RUN_NAME, channel, index), b"stranger")
            time.sleep(1.0)
            session.close()
            outcome = "joined"
        print(json.dumps({"attempt": attempt, "outcome": outcome}), flush=True)


def probe(endpoint: str, seconds: float, certs: Path | None = None) -> None:
    """Print a JSON snapshot of the run every PROBE_INTERVAL_S until every process has stopped.

    Transitions are counted per actor twice: all that crossed the router, and those routed
    while the buffer listened (from its first `running` heartbeat to the stop); pub/sub loses
    what is sent while no buffer subscribes. A tls/ endpoint needs the cluster's `certs`.
    """
    from pabal.transport import keys
    from pabal.transport.base import Channel
    from pabal.transport.zenoh_transport import ZenohTransport, session_config

    tls = _client_tls(certs / "ca.pem", certs) if certs else None
    transport = ZenohTransport(
        session_config("client", connect=[endpoint], tls=tls), run=RUN_NAME, sender="netns-probe"
    )
    beats_sub = transport.subscribe_key(keys.all_heartbeats(RUN_NAME), Channel.HEARTBEAT)
    chunks_sub = transport.subscribe_key(
        f"{keys.key(RUN_NAME, Channel.TRANSITIONS)}/*", Channel.TRANSITIONS
    )
    control_sub = transport.subscribe(Channel.CONTROL)
    beats: dict[str, dict[str, Any]] = {}
    sent: Counter[str] = Counter()
    delivered: Counter[str] = Counter()
    stopped = listening = False
    started = time.monotonic()
    next_print = started
    try:
        while time.monotonic() - started < seconds:
            # Stop first and beats last, so that a chunk counts as delivered only when it
            # arrived after the buffer was running and before the stop (never the reverse).
            stopped = stopped or any(c.ends_run for c in control_sub.drain())
            listening = (listening or _running(beats, "buffer:0")) and not stopped
            for chunk in chunks_sub.drain():
                sent[str(chunk.actor)] += len(chunk)
                if listening:
                    delivered[str(chunk.actor)] += len(chunk)
            for hb in beats_sub.drain():
                beats[f"{hb.role}:{hb.index}"] = {
                    "pid": hb.pid,
                    "state": hb.state,
                    "uptime": hb.uptime_s,
                    "counters": hb.counters,
                }
            if time.monotonic() >= next_print:
                next_print += PROBE_INTERVAL_S
                snapshot = {
                    "t": round(time.monotonic() - started, 2),
                    "beats": beats,
                    "transitions": dict(sent),
                    "delivered": dict(delivered),
                }
                print(json.dumps(snapshot), flush=True)
                if "owner:0" in beats and all(b["state"] == "stopped" for b in beats.values()):
                    return
            time.sleep(0.05)
    finally:
        transport.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    sub = parser.add_subparsers(dest="command")
    p = sub.add_parser("probe", help="(inside namespace A) print snapshots of the run")
    p.add_argument("--endpoint", required=True)
    p.add_argument("--certs", type=Path, help="the cluster's certificates, for a tls/ endpoint")
    p.add_argument("--seconds", type=float, default=80.0)
    s = sub.add_parser("stranger", help="(outside the cluster) try to join the run")
    s.add_argument("--address", required=True)
    s.add_argument("--certs", type=Path, required=True, help="the cluster's certificates")
    s.add_argument("--rogue", type=Path, required=True, help="certificates of another CA")
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--tls", action="store_true", help="mutual TLS, and a stranger")
    parser.add_argument("--out", type=Path, default=Path("runs/netns-demo"))
    args = parser.parse_args()
    if args.command == "probe":
        probe(args.endpoint, args.seconds, args.certs)
        return 0
    if args.command == "stranger":
        stranger(args.address, args.certs, args.rogue)
        return 0
    shutil.rmtree(args.out, ignore_errors=True)
    try:
        report = run_demo(args.out.resolve(), args.updates, tls=args.tls)
    except NetnsUnavailable as exc:
        print(f"netns demo cannot run here: {exc}", file=sys.stderr)
        return EXIT_CANNOT_RUN
    print(report.summary())
    problems = report.problems(args.updates)
    for problem in problems:
        print(f"problem: {problem}")
    print(f"logs: {args.out}/<node>/{RUN_NAME}/logs")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
