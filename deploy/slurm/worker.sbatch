#!/bin/bash
# crossview workers as a Slurm job array (docs/service.md, "Slurm"). Each array task is one
# `crossview worker`: it claims runs from the server until the queue stayed empty for
# CROSSVIEW_IDLE_EXIT seconds (or CROSSVIEW_MAX_RUNS runs are done), then the job ends by itself.
#
#   export CROSSVIEW_SERVER=http://head-node:8000                  # sbatch passes the environment
#   export CROSSVIEW_WORKER_TOKEN_FILE=$HOME/.config/crossview/worker-token   # chmod 600; default
#   sbatch --array=0-7 deploy/slurm/worker.sbatch                  # 8 CPU workers
#   sbatch --array=0-3 --gres=gpu:1 deploy/slurm/worker.sbatch     # 4 GPU workers (--device cuda)
#   sbatch --array=0-7 deploy/slurm/worker.sbatch --max-runs 5     # more worker flags after the script
#   export CROSSVIEW_WORKER_WEIGHTS_DIRS=/shared/weights            # where a spec's init / backbone_weights
#                                       # files may be read (docs/security/worker-files.md); none by default
#
# scancel, or the time limit, sends SIGTERM: the worker stops its run after the current iteration,
# checkpoints it, uploads what it has, releases the run (queued again at once, resumed from the
# checkpoint by another worker) and exits 0. --signal=B:TERM@120 sends it 120 s before the limit,
# time to do that before Slurm's SIGKILL (KillWait after the limit).
#
#SBATCH --job-name=crossview-worker
#SBATCH --cpus-per-task=4
#SBATCH --time=08:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --output=crossview-worker-%A_%a.out
# A GPU per worker: submit with --gres=gpu:1, or make the next line "#SBATCH --gres=gpu:1".
##SBATCH --gres=gpu:1
set -euo pipefail

: "${CROSSVIEW_SERVER:?set CROSSVIEW_SERVER to the crossview server URL (sbatch passes your environment)}"
token_file=${CROSSVIEW_WORKER_TOKEN_FILE:-$HOME/.config/crossview/worker-token}
if [ ! -r "$token_file" ]; then
  echo "worker.sbatch: no readable token file $token_file (crossview token create NAME --role worker > it;" \
       "or set CROSSVIEW_WORKER_TOKEN_FILE)" >&2
  exit 2
fi
# The token comes from the file only: sbatch copies the environment into the job, which slurmctld
# keeps in its state (and accounting, with AccountingStoreFlags=job_env) for the job's lifetime.
if [ -n "${CROSSVIEW_WORKER_TOKEN:-}" ]; then
  echo "worker.sbatch: ignoring CROSSVIEW_WORKER_TOKEN from the environment; the token is read from $token_file" >&2
fi
unset CROSSVIEW_WORKER_TOKEN

# One worker name per array task (a name: letters, digits, '.', '_', '-').
name="slurm-${SLURM_JOB_ID:-0}"
[ -n "${SLURM_ARRAY_JOB_ID:-}" ] && name="slurm-${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
# --gres=gpu:1 makes Slurm set CUDA_VISIBLE_DEVICES: the worker then reports the GPU.
device=${CROSSVIEW_WORKER_DEVICE:-cpu}
[ -z "${CROSSVIEW_WORKER_DEVICE:-}" ] && [ -n "${CUDA_VISIBLE_DEVICES:-}" ] && device=cuda
# The blob cache on the node's local disk (shared by the node's workers), not a shared home.
cache=${CROSSVIEW_WORKER_CACHE:-${TMPDIR:-/tmp}/crossview-worker-$(id -un)}
limits=(--idle-exit "${CROSSVIEW_IDLE_EXIT:-300}")
[ -n "${CROSSVIEW_MAX_RUNS:-}" ] && limits+=(--max-runs "$CROSSVIEW_MAX_RUNS")

# exec: the worker is the batch shell itself, so scancel's and --signal=B:'s SIGTERM reach it.
exec "${CROSSVIEW:-crossview}" worker --server "$CROSSVIEW_SERVER" --token-file "$token_file" \
  --name "$name" --threads "${SLURM_CPUS_PER_TASK:-1}" --device "$device" --cache-dir "$cache" \
  "${limits[@]}" "$@"
