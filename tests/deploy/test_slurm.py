"""deploy/slurm/worker.sbatch on a real single-node Slurm (tests/support/slurm.py: Debian's
slurmctld and slurmd on loopback, a munged of the test's own), against a real ``crossview serve``
that requires tokens, the worker token in a file.

Two array tasks drain a comparison. ``scancel`` of the task holding a run mid-way: the worker gets
SIGTERM, checkpoints and releases the run at once (the claim log says ``released``, long before the
10-minute lease could lapse), and the other task resumes it from the checkpoint to the end. Every
run succeeds, each metric series is complete, and the remaining task ends by itself (--idle-exit)
with exit code 0. Also: the script refuses to start without its token file (no Slurm needed).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import serve_process
from tests.server.rigdata import loaded_rig
from tests.support import slurm
from tests.worker.service import assert_series_complete, store_of, wait_for, wait_until_final

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "deploy" / "slurm" / "worker.sbatch"
# Long enough that a task is stopped mid-run (a warm worker trains ~10 iterations a second on one
# thread: the half left after the victim is picked is seconds), short enough for the suite.
SPEC = {"preset": "tiny", "input_size": 32, "iterations": 60, "eval_interval": 30, "log_interval": 10,
        "checkpoint_interval": 5, "record_views": 1, "supervised_batch": 2, "triplet_batch": 1,
        "bootstrap_iterations": 3, "device": "cpu", "seed": 3}
LEASE_SECONDS = 600  # a release that waited for the lease to lapse would take this long


@pytest.fixture
def cluster(tmp_path):
    why = slurm.unavailable()
    if why:
        pytest.skip(why)
    with slurm.SlurmCluster(tmp_path / "slurm", cpus=2) as running:
        yield running


def crossview_command(folder: Path) -> Path:
    """An executable ``crossview`` running this checkout with this interpreter (what the sbatch
    script's CROSSVIEW names; a user's is the one on PATH)."""
    path = folder / "crossview"
    path.write_text(f"#!/bin/sh\nexec {sys.executable} -m crossview.cli \"$@\"\n")
    path.chmod(0o755)
    return path


def holder(services, task_names: dict[int, str]) -> tuple[int, str, int] | None:
    """(run, array task name, worker id) of a run that is running with a checkpoint sent."""
    store = store_of(services)
    for run, attempt, worker, outcome in store.claim_log():
        if outcome is None and (checkpoint := store.latest_checkpoint(run)) is not None \
                and checkpoint.iteration <= SPEC["iterations"] // 2:
            name = task_names.get(worker) or store.worker(worker).name
            task_names[worker] = name
            return run, name, worker
    return None


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_two_array_tasks_drain_a_comparison_and_scancel_releases_the_run(cluster, settings, synth_folder, tmp_path):
    from crossview.server.services.container import Services

    services = Services.open(settings)
    try:
        user = services.tokens.create("tester", "user")[1]
        token_file = tmp_path / "worker-token"
        token_file.write_text(services.tokens.create("slurm", "worker")[1] + "\n")
        token_file.chmod(0o600)
        env = {"CROSSVIEW_LEASE_SECONDS": str(LEASE_SECONDS), "CROSSVIEW_LEASE_SWEEP_SECONDS": "0.5"}
        with serve_process(settings, "--workers", "0", "--require-tokens", env=env) as url:
            api = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {user}"}, timeout=60)
            rig = loaded_rig(api, synth_folder)
            reply = api.post("/api/comparisons", json={"rig": str(rig["id"]), "base_spec": SPEC, "label_pool": "all",
                                                       "methods": ["no_aug", "prior"], "labeled": [2, 3]})
            assert reply.status_code == 201, reply.text
            runs = [r["id"] for r in reply.json()["runs"]]
            assert len(runs) == 4

            out = tmp_path / "jobs"
            out.mkdir()
            job_env = {"CROSSVIEW_SERVER": url, "CROSSVIEW_WORKER_TOKEN_FILE": str(token_file),
                       "CROSSVIEW": str(crossview_command(tmp_path)), "CROSSVIEW_IDLE_EXIT": "3",
                       "CROSSVIEW_WORKER_CACHE": str(tmp_path / "cache"),
                       # A token in the environment is ignored (the file's is used): this one would be refused.
                       "CROSSVIEW_WORKER_TOKEN": "cv_not-the-token",
                       "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
            submitted = cluster.run("sbatch", "--parsable", "--array=0-1", "--cpus-per-task=1", f"--chdir={out}",
                                    f"--output={out}/%A_%a.out", str(SCRIPT),
                                    "--no-warm-up", "--poll-seconds", "0.2", "--upload-seconds", "0.5",
                                    env=job_env)
            job = submitted.stdout.strip().split(";")[0]
            task_log = lambda name: out / f"{name.removeprefix('slurm-')}.out"  # noqa: E731

            # A task mid-run (a checkpoint sent, iterations left): scancel it.
            names: dict[int, str] = {}
            run, victim, victim_id = wait_for(lambda: holder(services, names), 240, "a task to hold a run mid-way",
                                              interval=0.2)
            assert victim in (f"slurm-{job}_0", f"slurm-{job}_1"), victim
            cancelled_at = time.monotonic()
            cluster.run("scancel", victim.removeprefix("slurm-"))

            # Released on SIGTERM, at once: not the lease lapsing (10 minutes).
            def released():
                outcomes = [o for r, a, w, o in store_of(services).claim_log(run) if a == 1]
                return outcomes == ["released"]
            wait_for(released, 60, f"run {run} to be released by {victim}", interval=0.1)
            assert time.monotonic() - cancelled_at < 40  # KillWait (30 s) and a margin
            wait_for(lambda: cluster.job(victim.removeprefix("slurm-"))["JobState"] == "CANCELLED", 60,
                     f"{victim} to end")
            victim_log = task_log(victim).read_text()
            assert "ignoring CROSSVIEW_WORKER_TOKEN from the environment" in victim_log, victim_log[-3000:]
            assert "SIGTERM: stopping after the current iteration" in victim_log, victim_log[-3000:]
            assert f"run {run}: released after iteration" in victim_log, victim_log[-3000:]

            # Every run succeeds; the released one was resumed by the other task.
            states = wait_until_final(services, runs, timeout=300)
            logs = "\n".join(p.read_text()[-3000:] for p in sorted(out.glob("*.out")))
            assert states == {r: "succeeded" for r in runs}, logs
            log = store_of(services).claim_log(run)
            assert [(a, o) for _, a, _, o in log] == [(1, "released"), (2, "succeeded")], log
            survivor = store_of(services).worker(log[1][2]).name
            assert survivor != victim and survivor in (f"slurm-{job}_0", f"slurm-{job}_1"), (survivor, victim)
            assert f"run {run}: resuming from the checkpoint of iteration" in task_log(survivor).read_text()
            for each in runs:
                assert_series_complete(services, each, SPEC["iterations"])
            # A released attempt is no failure: the run's error is empty.
            assert services.runs.get(run).error is None

            # The other task ends by itself once the queue stayed empty for 3 s, exit code 0.
            survivor_task = survivor.removeprefix("slurm-")
            wait_for(lambda: cluster.job(survivor_task)["JobState"] == "COMPLETED", 60, f"{survivor} to end by itself")
            assert cluster.job(survivor_task)["ExitCode"] == "0:0"
            assert "the queue stayed empty for 3 s: stopping" in task_log(survivor).read_text()
            api.close()
    finally:
        services.close()


def test_the_script_refuses_to_start_without_a_readable_token_file(tmp_path):
    # Run by bash directly (what slurmstepd does with the batch script): it stops before the worker.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CROSSVIEW", "SLURM"))}
    missing = tmp_path / "no-such-token"
    done = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=30,
                          env={**env, "CROSSVIEW_SERVER": "http://127.0.0.1:1",
                               "CROSSVIEW_WORKER_TOKEN_FILE": str(missing), "CROSSVIEW": "/bin/false"})
    assert done.returncode == 2, done.stderr
    assert f"worker.sbatch: no readable token file {missing}" in done.stderr
    done = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=30, env=env)
    assert done.returncode != 0 and "set CROSSVIEW_SERVER to the crossview server URL" in done.stderr
