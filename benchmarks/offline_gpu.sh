#!/usr/bin/env bash
# The offline arm-task table of issue 44 on one GPU, cut-proof (docs/offline.md, "The arm-task table"):
#
#   bash benchmarks/offline_gpu.sh OUT            # arm_push, arm_button_press × medium, expert,
#                                                 # medium-replay, medium-expert × bc, iql, pt, ipl,
#                                                 # cpl at 100 / 500 / 2,000 oracle labels, 4 seeds
#   ... --limit S                                 # every step under an S-second timeout instead of its own
#   ... --plan                                    # print the steps and their limits, run nothing
#   ... --parallel                                # each task's steps in a process of their own, side
#                                                 # by side on the one GPU (each takes 45 % of its memory):
#                                                 # one task compiles while the other trains
#   ... --toy                                     # the same steps on point_mass at CPU toy sizes
#                                                 # (tests/test_offline_gpu_script.py)
#   OFFLINE_SET="num_updates=20000 eval_every=5000" bash ...   # extra overrides for every learner
#   OFFLINE_TASKS=arm_push bash ...               # only these tasks (comma-separated)
#   OFFLINE_DATASETS=medium,expert OFFLINE_LEARNERS=iql bash ...   # only these datasets, learners
#                                                 # (no medium_replay: no replay run either)
#   OFFLINE_WORK=DIR (default /tmp/offline_gpu_work, the toy's OUT/../offline_toy_work)
#
# The steps and their sizes are benchmarks/offline_gpu.py's (`plan`): per task the datasets made
# from the committed GT-SAC bundles (results/gpu/run12_session40/rlif_vs_rlhf_work/experts), then
# the learners on each dataset, one step a (task, dataset), each learner's seeds (× label budgets)
# one program. Each step runs under its own `timeout`; its log goes to OUT/log.txt and its status
# to OUT/steps.jsonl. After every step, and every OFFLINE_KEEP_S (30) s while one runs, the table
# so far is written (OUT/offline_table.{md,csv,json}: every (task, dataset, learner, budget) row,
# "missing" where none yet) and the work directory is packed into OUT/offline.tgz (less the replay
# run's checkpoints, the datasets' hdf5 files, which the seeds remake, and the compile cache).
# A step that finished is marked done in the work directory and skipped next time: rerun the same
# command on the same (warm) machine to continue a cut call; a cut learn step keeps its learners
# that finished. OUT stays two files deep (a device returns few, shallow files).
set -uo pipefail
usage="usage: offline_gpu.sh OUT [--toy] [--limit S] [--plan] [--parallel]"
[ $# -ge 1 ] || { echo "$usage" >&2; exit 2; }
cmdline="bash benchmarks/offline_gpu.sh $*"
out=$1
shift
toy=""
plan=""
parallel=""
while [ $# -gt 0 ]; do
  case "$1" in
    --toy) toy=--toy; shift ;;
    --plan) plan=1; shift ;;
    --parallel) parallel=1; shift ;;
    --limit)
      [ $# -ge 2 ] && [[ "$2" =~ ^[1-9][0-9]*$ ]] || { echo "offline_gpu.sh: --limit takes whole seconds ≥ 1" >&2; exit 2; }
      limit_all=$2; shift 2 ;;
    *) echo "offline_gpu.sh: unknown argument $1; $usage" >&2; exit 2 ;;
  esac
done
cd "$(dirname "$0")/.." || exit 2
py=${PYTHON:-python3}
drv="benchmarks/offline_gpu.py"
mapfile -t steps < <($py $drv plan $toy) || exit 2
[ ${#steps[@]} -gt 0 ] || { echo "offline_gpu.sh: no steps planned" >&2; exit 2; }
if [ -n "$plan" ]; then
  total=0
  for line in "${steps[@]}"; do
    read -r name lim args <<< "$line"
    lim=${limit_all:-$lim}
    total=$((total + lim))
    printf '%-34s %4d s  %s\n' "$name" "$lim" "$args"
  done
  echo "at most $total s"
  exit 0
fi
mkdir -p "$out"
out=$(cd "$out" && pwd)
if [ -n "$toy" ]; then
  work=${OFFLINE_WORK:-$(dirname "$out")/offline_toy_work}
else
  work=${OFFLINE_WORK:-/tmp/offline_gpu_work}
fi
mkdir -p "$work/done"
work=$(cd "$work" && pwd)
export OFFLINE_WORK=$work OFFLINE_COMMAND=$cmdline
export PBRL_JAX_CACHE_DIR=${PBRL_JAX_CACHE_DIR:-$work/xla_cache}
keep_s=${OFFLINE_KEEP_S:-30}

# pack: the table so far into OUT, then the work directory into OUT/offline.tgz (via a .tmp: a
# cut mid-pack leaves the previous one). Files changing while it packs (tar's exit 1) are fine.
pack() {
  # one pack at a time (--parallel: the tasks' loops and keepers pack into the same files)
  exec 9> "$work/.pack.lock"
  flock 9
  $py $drv table $toy --work "$work" --out "$out" >> "$out/log.txt" 2>&1
  local rc=0
  tar -czf "$out/offline.tgz.tmp" --exclude=checkpoints --exclude='*.hdf5' --exclude=xla_cache \
    --exclude='*.tmp' --exclude='.step_ended.*' --exclude=.pack.lock --warning=no-file-changed --warning=no-file-removed --ignore-failed-read \
    -C "$(dirname "$work")" "$(basename "$work")" 2>> "$out/log.txt" || rc=$?
  [ "$rc" -le 1 ] && mv "$out/offline.tgz.tmp" "$out/offline.tgz"
  flock -u 9
  return 0
}

# step NAME LIMIT ARGS...: the driver's ARGS under the limit (--limit's, if given), skipped if done
step() {
  local name=$1 limit=${limit_all:-$2}
  shift 2
  if [ -e "$work/done/$name" ]; then
    printf '{"step": "%s", "rc": "done before"}\n' "$name" >> "$out/steps.jsonl"
    return 0
  fi
  echo "=== $name (limit ${limit}s): $drv $*" | tee -a "$out/log.txt"
  local t0 rc keeper
  t0=$(date +%s.%N)
  local ended="$work/.step_ended.$name"
  rm -f "$ended"
  (for ((i = 1; ; i++)); do
    sleep 1
    [ -e "$ended" ] && break
    (( i % keep_s == 0 )) && pack
  done) &
  keeper=$!
  timeout --signal=TERM --kill-after=10 "$limit" $py $drv "$@" $toy --work "$work" < /dev/null 2>&1 \
    | tee -a "$out/log.txt"
  rc=${PIPESTATUS[0]}
  touch "$ended"
  wait "$keeper"
  [ "$rc" -eq 0 ] && touch "$work/done/$name"
  printf '{"step": "%s", "rc": %d, "wall_s": %s, "limit_s": %d}\n' \
    "$name" "$rc" "$(awk "BEGIN {printf \"%.1f\", $(date +%s.%N) - $t0}")" "$limit" >> "$out/steps.jsonl"
  pack
}

run_steps() {  # run_steps [TASK]: the plan's steps in order (of TASK only, if given)
  local line name lim args
  for line in "${steps[@]}"; do
    read -r name lim args <<< "$line"
    [ -n "${1:-}" ] && [ "${name%%.*}" != "$1" ] && continue
    # shellcheck disable=SC2086  # $args: the driver's words on purpose
    step "$name" "$lim" $args
  done
}
if [ -n "$parallel" ]; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.45}
  pids=()
  for task in $(printf '%s\n' "${steps[@]}" | sed 's/\..*//' | awk '!seen[$0]++'); do
    run_steps "$task" &
    pids+=($!)
  done
  wait "${pids[@]}"
else
  run_steps
fi
pack
echo "table: $out/offline_table.md"
