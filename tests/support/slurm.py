"""A real single-node Slurm cluster on loopback for the tests: Debian's ``slurm-wlm`` (slurmctld,
slurmd and the client commands) and ``munge``, all started here and stopped at the end.

Nothing of the machine's own Slurm or munge set-up is used: a munge key and a ``munged`` of its
own (as the munge user, which munged insists on), a ``slurm.conf`` of its own (free loopback
ports, state and spool folders in the test's folder, no accounting, no cgroups), and the two
daemons in the foreground (``-D``). The client commands find the cluster through ``SLURM_CONF``
in :attr:`SlurmCluster.env`. It needs root: slurmd starts jobs as their user, and munged runs as
``munge``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from tests.support.servers import free_port, stop_processes

BINARIES = ("/usr/sbin/slurmctld", "/usr/sbin/slurmd", "/usr/sbin/munged", "/usr/bin/sbatch", "/usr/bin/scancel",
            "/usr/bin/squeue", "/usr/bin/scontrol", "/usr/bin/sinfo")


def unavailable() -> str | None:
    """Why a cluster cannot start here (None: it can)."""
    missing = [b for b in BINARIES if not os.access(b, os.X_OK)]
    if missing:
        return (f"Debian's slurm-wlm and munge are not installed ({', '.join(missing)} missing; "
                "./dev setup as root installs them)")
    if os.geteuid() != 0:
        return "the test cluster's slurmd and munged are started as root (slurmd runs jobs as their user)"
    try:
        import pwd

        pwd.getpwnam("munge")
    except KeyError:
        return "no munge user (the munge package creates it)"
    return None


SLURM_CONF = """\
ClusterName=crossview-test
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={slurmd_port}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={munge_socket}
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool
SlurmctldPidFile={root}/slurmctld.pid
SlurmdPidFile={root}/slurmd.pid
SlurmctldLogFile={root}/slurmctld.log
SlurmdLogFile={root}/slurmd.log
# No cgroups here: processes tracked by their parent, no task binding, no accounting.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/builtin
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
SlurmdParameters=config_overrides
# scancel and the time limit send SIGTERM, then SIGKILL after KillWait seconds (Slurm's default).
KillWait=30
MinJobAge=600
NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN
PartitionName=test Nodes=localhost Default=YES MaxTime=INFINITE State=UP
"""


class SlurmCluster:
    """``with SlurmCluster(root, cpus=2) as cluster:`` a cluster whose node has ``cpus`` CPUs;
    :meth:`run` runs a client command (sbatch, scancel ...) against it."""

    def __init__(self, root: Path, cpus: int = 2, timeout: float = 60):
        self.root = Path(root)
        self.cpus = cpus
        self.timeout = timeout
        self.procs: list[subprocess.Popen] = []
        self.munge_dir: Path | None = None
        self.conf = self.root / "slurm.conf"
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}

    # ------------------------------------------------------------------ start and stop
    def __enter__(self) -> "SlurmCluster":
        try:
            self._start()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.procs:
                self._cancel_everything()
        finally:
            stop_processes(reversed(self.procs), timeout=20)
            if self.munge_dir is not None:
                shutil.rmtree(self.munge_dir, ignore_errors=True)

    def _start(self) -> None:
        for folder in ("state", "spool"):
            (self.root / folder).mkdir(parents=True, exist_ok=True)
        socket = self._start_munged()
        self.conf.write_text(SLURM_CONF.format(ctld_port=free_port(), slurmd_port=free_port(), root=self.root,
                                               munge_socket=socket, cpus=self.cpus))
        self._daemon("slurmctld", "/usr/sbin/slurmctld", "-D", "-i", "-f", str(self.conf))
        self._daemon("slurmd", "/usr/sbin/slurmd", "-D", "-N", "localhost", "-f", str(self.conf))
        self._wait_until_idle()

    def _start_munged(self) -> Path:
        """A munged of its own, as the munge user, with a fresh key; returns its socket. Its
        folders are outside the test's (root-only) folder: munged refuses a socket folder that
        not everyone may enter, and a key anyone but munge may read."""
        import pwd

        munge = pwd.getpwnam("munge")
        self.munge_dir = Path(tempfile.mkdtemp(prefix="crossview-munge-"))
        os.chmod(self.munge_dir, 0o755)
        private, public = self.munge_dir / "private", self.munge_dir / "socket"
        for folder, mode in ((private, 0o700), (public, 0o755)):
            folder.mkdir()
            os.chown(folder, munge.pw_uid, munge.pw_gid)
            os.chmod(folder, mode)
        key = private / "munge.key"
        key.write_bytes(os.urandom(1024))
        os.chown(key, munge.pw_uid, munge.pw_gid)
        os.chmod(key, 0o400)
        socket = public / "munge.socket"
        self._daemon("munged", "/usr/sbin/munged", "--foreground", f"--socket={socket}", f"--key-file={key}",
                     f"--pid-file={private / 'munged.pid'}", f"--log-file={private / 'munged.log'}",
                     f"--seed-file={private / 'munged.seed'}", user=munge.pw_uid, group=munge.pw_gid)
        self._wait(lambda: socket.exists(), "munged's socket", "munged")
        return socket

    def _daemon(self, name: str, *command: str, **user) -> None:
        with open(self.root / f"{name}.out", "wb") as out:
            extra = {"extra_groups": []} if user else {}
            self.procs.append(subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=self.env,
                                               **user, **extra))

    def _wait(self, ready, what: str, logs: str = "") -> None:
        deadline = time.monotonic() + self.timeout
        while not ready():
            for proc in self.procs:
                if proc.poll() is not None:
                    raise RuntimeError(f"{proc.args[0]} exited {proc.returncode} waiting for {what}:\n{self.logs()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out after {self.timeout} s waiting for {what}:\n{self.logs()}")
            time.sleep(0.2)

    def _wait_until_idle(self) -> None:
        def idle() -> bool:
            done = self.run("sinfo", "-h", "-N", "-o", "%T", check=False)
            return done.returncode == 0 and done.stdout.strip() == "idle"
        self._wait(idle, "the node to be idle")

    def _cancel_everything(self) -> None:
        """scancel what is left and wait (up to KillWait and a margin) until no job runs: slurmd's
        job steps (slurmstepd) are daemons of their own, which stopping slurmd would leave behind."""
        jobs = self.run("squeue", "-h", "-o", "%A", check=False).stdout.split()
        if jobs:
            self.run("scancel", *jobs, check=False)
            deadline = time.monotonic() + 45
            while self.run("squeue", "-h", "-o", "%A", check=False).stdout.split() and time.monotonic() < deadline:
                time.sleep(0.5)

    # ------------------------------------------------------------------ using it
    def run(self, *command: str, check: bool = True, env: dict | None = None) -> subprocess.CompletedProcess:
        """A client command (sbatch, squeue, scancel, scontrol, sinfo) against this cluster."""
        done = subprocess.run(command, capture_output=True, text=True, env={**self.env, **(env or {})}, timeout=60)
        if check and done.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} exited {done.returncode}: {done.stderr}\n{self.logs()}")
        return done

    def job(self, job: str) -> dict[str, str]:
        """``scontrol show job JOB`` as KEY=VALUE pairs (JobState, ExitCode ...)."""
        text = self.run("scontrol", "show", "job", "-o", job).stdout
        return dict(field.split("=", 1) for field in text.split() if "=" in field)

    def logs(self) -> str:
        parts = []
        for name in ("munged.out", "slurmctld.out", "slurmd.out", "slurmctld.log", "slurmd.log"):
            path = self.root / name
            if path.exists():
                parts.append(f"--- {name}\n{path.read_text(errors='replace')[-3000:]}")
        return "\n".join(parts)
