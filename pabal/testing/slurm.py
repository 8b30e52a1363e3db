"""A real Slurm cluster on this machine: slurmctld and three slurmd, each slurmd a node of its
own in a network namespace (and a UTS namespace, so that it has its own hostname), munge for
authentication, as Debian's Slurm packages install them.

Namespace A (10.216.0.1) holds slurmctld (hostname `ctl`) and node n1; B and C hold n2 and n3,
all on pabal.testing.netns's bridge. Every namespace's /etc/hosts (`ip netns exec` mounts
/etc/netns/NAME/hosts over it) names the nodes, so jobs reach one another by hostname as on a
real cluster. The commands (sbatch, squeue, scontrol, scancel) run in namespace A.

    sudo .venv/bin/python -m pabal.testing.slurm [--install]     # start, print sinfo, stop

Needs root and iproute2; `--install` (or `ensure_installed`) installs Debian's slurmctld,
slurmd, slurm-client and munge when they are missing. Raises SlurmUnavailable (exit 77) where
Slurm cannot be installed or started.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import cast

from pabal.testing.netns import Namespaces, NetnsUnavailable

SUBNET = "10.216.0"
NODES = ("n1", "n2", "n3")  # node i runs in namespace i
CONTROLLER = "ctl"
PACKAGES = ("slurmctld", "slurmd", "slurm-client", "munge")
EXIT_CANNOT_RUN = 77
MUNGE_SOCKET_DIR = Path("/run/munge")
CGROUP_CONF = "CgroupPlugin=cgroup/v1\nCgroupMountpoint=/sys/fs/cgroup\n"


class SlurmUnavailable(Exception):
    """Slurm cannot be installed or started here; one line."""


def ensure_installed() -> None:
    """Debian's Slurm and munge, installed with apt-get when a command is missing."""
    if all(shutil.which(c) for c in ("slurmctld", "slurmd", "sbatch", "munged")):
        return
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise SlurmUnavailable("Slurm is not installed, and installing it needs root and apt-get")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for argv in (
        ["apt-get", "update", "-qq"],
        ["apt-get", "install", "-y", "-qq", "--no-install-recommends", *PACKAGES],
    ):
        done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise SlurmUnavailable(f"{' '.join(argv[:2])} failed: {last}")


def slurm_conf(root: Path, ns: Namespaces, cpus: int) -> str:
    """One controller, three nodes of `cpus` CPUs; no cgroups, accounting or MPI."""
    nodes = "\n".join(
        f"NodeName={name} NodeAddr={ns.address(i)} CPUs={cpus} RealMemory=2000 State=UNKNOWN"
        for i, name in enumerate(NODES)
    )
    return f"""\
ClusterName=pabal
SlurmctldHost={CONTROLLER}({ns.address(0)})
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool/%n
SlurmctldPidFile={root}/slurmctld.pid
SlurmdPidFile={root}/slurmd-%n.pid
SlurmctldLogFile={root}/slurmctld.log
SlurmdLogFile={root}/slurmd-%n.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/builtin
MpiDefault=none
ReturnToService=2
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=600
KillWait=30
{nodes}
PartitionName=debug Nodes={",".join(NODES)} Default=YES MaxTime=INFINITE State=UP
"""


class LocalSlurm:
    """Start with `start()`, stop with `stop()` (or use it as a context manager)."""

    def __init__(self, root: Path, cpus: int | None = None) -> None:
        self.root = root
        self.ns = Namespaces(f"slurm{uuid.uuid4().hex[:4]}", count=len(NODES), subnet=SUBNET)
        self.conf = root / "slurm.conf"
        self.cpus = cpus or len(os.sched_getaffinity(0))
        self.daemons: list[subprocess.Popen] = []
        self._munged: subprocess.Popen | None = None
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}

    def __enter__(self) -> LocalSlurm:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, timeout_s: float = 60.0) -> None:
        ensure_installed()
        for sub in ("state", *(f"spool/{name}" for name in NODES)):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        try:
            self.ns.create()
        except NetnsUnavailable as exc:
            raise SlurmUnavailable(str(exc)) from None
        self._write_hosts()
        self._start_munge()
        self.conf.write_text(slurm_conf(self.root, self.ns, self.cpus))
        # slurmd loads a cgroup plugin whatever it tracks processes with; name the v1 one
        # (its autodetection fails where /sys/fs/cgroup is a tmpfs holding v1 hierarchies).
        (self.root / "cgroup.conf").write_text(CGROUP_CONF)
        self.daemons.append(self._daemon(0, CONTROLLER, ["slurmctld", "-D", "-i"]))
        for i, name in enumerate(NODES):
            self.daemons.append(self._daemon(i, name, ["slurmd", "-D"]))
        self._wait_idle(timeout_s)

    def _write_hosts(self) -> None:
        lines = ["127.0.0.1 localhost", f"{self.ns.address(0)} {CONTROLLER}"]
        lines += [f"{self.ns.address(i)} {name}" for i, name in enumerate(NODES)]
        for name in self.ns.names:
            folder = Path("/etc/netns") / name
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "hosts").write_text("\n".join(lines) + "\n")

    def _start_munge(self) -> None:
        """munged, unless one answers already (munge's socket is a file: every namespace
        reaches it)."""
        if subprocess.run(["munge", "-n"], capture_output=True, check=False).returncode == 0:
            return
        MUNGE_SOCKET_DIR.mkdir(parents=True, exist_ok=True)
        shutil.chown(MUNGE_SOCKET_DIR, "munge", "munge")
        argv = ["runuser", "-u", "munge", "--", "munged", "-F"]
        self._munged = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if subprocess.run(["munge", "-n"], capture_output=True, check=False).returncode == 0:
                return
            time.sleep(0.2)
        raise SlurmUnavailable("munged did not start")

    def _daemon(self, i: int, hostname: str, argv: list[str]) -> subprocess.Popen:
        """A daemon in namespace i, in a UTS namespace of its own named `hostname`."""
        inner = f"hostname {hostname} && exec {' '.join(argv)} -f {self.conf}"
        wrapped = self.ns.exec_argv(i, ["unshare", "--uts", "sh", "-c", inner])
        log = (self.root / f"{hostname}.out").open("w")
        return subprocess.Popen(wrapped, stdout=log, stderr=subprocess.STDOUT, env=self.env)

    def _wait_idle(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        states = ""
        while time.monotonic() < deadline:
            # Each daemon started from an argv list (_daemon).
            dead = [cast(list[str], d.args) for d in self.daemons if d.poll() is not None]
            if dead:
                raise SlurmUnavailable(f"a Slurm daemon exited at start: {dead[0][-1]}")
            done = self.command(["sinfo", "-h", "-N", "-o", "%N %T"], check=False)
            states = done.stdout.strip()
            if done.returncode == 0 and states.count("idle") == len(NODES):
                return
            time.sleep(0.5)
        raise SlurmUnavailable(f"nodes not idle within {timeout_s:.0f} s: {states or 'no sinfo'}")

    def command(
        self, argv: list[str], env: dict[str, str] | None = None, check: bool = True
    ) -> subprocess.CompletedProcess:
        """A Slurm command, run in namespace A (where the controller's address is)."""
        return subprocess.run(
            self.ns.exec_argv(0, argv),
            env={**self.env, **(env or {})},
            capture_output=True,
            text=True,
            timeout=60,
            check=check,
        )

    def submit(self, argv: list[str], env: dict[str, str], cwd: Path) -> int:
        """`sbatch --parsable ARGV` from `cwd`; the job id."""
        done = subprocess.run(
            self.ns.exec_argv(0, ["sbatch", "--parsable", *argv]),
            env={**self.env, **env},
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        if done.returncode != 0:
            raise RuntimeError(f"sbatch failed: {done.stderr.strip()}")
        return int(done.stdout.strip().split(";")[0])

    def job_state(self, job: int) -> str:
        out = self.command(["scontrol", "show", "job", "-o", str(job)], check=False).stdout
        fields = dict(f.split("=", 1) for f in out.split() if "=" in f)
        return fields.get("JobState", "UNKNOWN")

    def wait_for(self, job: int, states: set[str], timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        state = self.job_state(job)
        while state not in states and time.monotonic() < deadline:
            time.sleep(1.0)
            state = self.job_state(job)
        return state

    def stop(self) -> None:
        for daemon in self.daemons:
            with contextlib.suppress(ProcessLookupError):
                daemon.send_signal(signal.SIGTERM)
        for daemon in self.daemons:
            try:
                daemon.wait(timeout=15)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
        self.daemons = []
        self.ns.destroy()  # and whatever job processes still run inside
        for name in self.ns.names:
            shutil.rmtree(Path("/etc/netns") / name, ignore_errors=True)
        if self._munged is not None:
            self._munged.terminate()
            self._munged.wait(timeout=10)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--install", action="store_true", help="install Slurm when missing")
    parser.add_argument("--root", type=Path, help="state and logs (default: a new temp dir)")
    args = parser.parse_args(argv)
    try:
        if args.install:
            ensure_installed()
        with LocalSlurm(args.root or Path(tempfile.mkdtemp(prefix="pabal-slurm-"))) as slurm:
            print(slurm.command(["sinfo", "-N"]).stdout, end="")
    except SlurmUnavailable as exc:
        print(f"pabal.testing.slurm: cannot run here: {exc}", file=sys.stderr)
        return EXIT_CANNOT_RUN
    return 0


if __name__ == "__main__":
    sys.exit(main())
