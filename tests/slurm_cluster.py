"""A single-node SLURM cluster brought up by hand for tests (munged, slurmctld, slurmd as root).

Everything lives in one scratch folder: the munge key and socket, slurm.conf
(one node, one partition, no accounting; a time limit's SIGTERM is followed by
SIGKILL KILL_WAIT s later, with no grace minutes, to each job step's process group,
which also holds a process whose parent died), state and spool directories, logs;
every finished job is a line of log/jobcomp.txt (JobId=..., TimeLimit=...).
Clients find it through SLURM_CONF.  The daemons are stopped by process id.
"""
import os
import shutil
import signal
import socket
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

KILL_WAIT = 30      # s from a time limit's SIGTERM to SIGKILL: room for a run to save its taps
DAEMONS = ("munged", "mungekey", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo")


def available():
    return all(shutil.which(d) for d in DAEMONS) and os.geteuid() == 0


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def slurm_cluster(root: Path, cpus=2, memory_mb=16000):
    root = Path(root)
    for sub in ("state", "spool", "log", "munge"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    os.chmod(root / "munge", 0o700)
    host = socket.gethostname().split(".")[0]
    key, sock = root / "munge" / "munge.key", root / "munge" / "munge.socket"
    subprocess.run(["mungekey", "--create", f"--keyfile={key}", "--force"], check=True, capture_output=True)
    os.chmod(key, 0o600)
    conf = root / "slurm.conf"
    ctl_port, d_port = _free_port(), _free_port()
    conf.write_text(f"""ClusterName=taprelax-test
SlurmctldHost={host}
SlurmctldPort={ctl_port}
SlurmdPort={d_port}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={sock}
CredType=cred/munge
StateSaveLocation={root / 'state'}
SlurmdSpoolDir={root / 'spool'}
SlurmctldPidFile={root / 'slurmctld.pid'}
SlurmdPidFile={root / 'slurmd.pid'}
SlurmctldLogFile={root / 'log' / 'slurmctld.log'}
SlurmdLogFile={root / 'log' / 'slurmd.log'}
ProctrackType=proctrack/pgid
TaskPlugin=task/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/filetxt
JobCompLoc={root / 'log' / 'jobcomp.txt'}
KillWait={KILL_WAIT}
OverTimeLimit=0
MailProg=/bin/true
NodeName={host} CPUs={cpus} RealMemory={memory_mb} State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP
""")
    env = dict(os.environ, SLURM_CONF=str(conf))
    # srun inside a batch job reads the default location, not SLURM_CONF: put the
    # file there too, but never over a real cluster's configuration
    system_conf = Path("/etc/slurm/slurm.conf")
    if system_conf.exists() and not system_conf.is_symlink():
        raise RuntimeError(f"{system_conf} exists: not bringing up a test cluster over a real one")
    system_conf.parent.mkdir(parents=True, exist_ok=True)
    if system_conf.is_symlink():
        system_conf.unlink()
    system_conf.symlink_to(conf)
    procs = []
    try:
        procs.append(subprocess.Popen(["munged", "-F", "--force", f"--key-file={key}", f"--socket={sock}",
                                       f"--pid-file={root / 'munge' / 'munged.pid'}",
                                       f"--log-file={root / 'log' / 'munged.log'}",
                                       f"--seed-file={root / 'munge' / 'munged.seed'}"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait(lambda: sock.exists(), 10, "munged did not start")
        procs.append(subprocess.Popen(["slurmctld", "-D", "-i", "-f", str(conf)], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen(["slurmd", "-D", "-f", str(conf), "-N", host], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait(lambda: "idle" in subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True,
                                                 text=True).stdout, 60,
              f"the SLURM node did not come up (see {root / 'log'})")
        yield env
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if system_conf.is_symlink():
            system_conf.unlink()


def _wait(ok, seconds, message):
    end = time.time() + seconds
    while time.time() < end:
        if ok():
            return
        time.sleep(0.2)
    raise RuntimeError(message)
