#!/usr/bin/env bash
# Every GPU figure of pbrl_jax, in priority order, cut-proof (run from the project root):
#
#   bash benchmarks/gpu_all.sh OUT                 # default part: fits one 10-minute run on an H100
#   bash benchmarks/gpu_all.sh OUT --full 1        # longer figures, part 1 of 18 (each ≤ 10 min;
#                                                    1's last step may be cut: see below)
#   bash benchmarks/gpu_all.sh OUT --full 2
#   bash benchmarks/gpu_all.sh OUT --full 3        # … up to --full 7 (the methods table; 12: its RIME)
#   bash benchmarks/gpu_all.sh OUT --full 8        # RLIF vs RLHF (pbrl compare), rerun to continue a cut one
#   bash benchmarks/gpu_all.sh OUT --full 9        # PEBBLE and GT-SAC on arm_push (10: arm_button_press)
#   bash benchmarks/gpu_all.sh OUT --full 11       # figure 1 with a bf16 reward model, float32 beside it
#   bash benchmarks/gpu_all.sh OUT --full 13       # PEBBLE and GT-SAC seed scaling 1 → 16 on arm_reach
#   bash benchmarks/gpu_all.sh OUT --full 14       # figure 1 with XLA's command buffers for loops, default beside it
#   bash benchmarks/gpu_all.sh OUT --full 15       # compile and run time with XLA's autotuning off, default beside it
#   bash benchmarks/gpu_all.sh OUT --full 16       # the inner loops' FLOP and byte rates, the fit in bf16 beside
#   bash benchmarks/gpu_all.sh OUT --full 17       # figure 1 as whole runs, with B-Pref's reward schedule beside
#   bash benchmarks/gpu_all.sh OUT --full 18       # the methods table's MRN and REED rows
#   bash benchmarks/gpu_all.sh OUT --toy           # CPU smoke test at toy sizes (tests/test_gpu_all.py)
#   ... --tar FILE.tgz                             # pack OUT into FILE after every step (default
#                                                    OUT/results.tgz: see below)
#   ... --only NAME[,NAME]                         # run only these steps of the part (as named in
#                                                    OUT/steps.jsonl): to redo a cut one, or to fit
#                                                    a short device budget
#   ... --plan                                     # print the part's steps and limits (and their
#                                                    sum, the most device time it can take); run
#                                                    nothing, write nothing
#   ... --compare-from DIR                         # start --full 8's work directory from DIR (an
#                                                    earlier call's OUT/rlif_vs_rlhf/work, brought
#                                                    back and carried): its experts and finished arms
#                                                    are reused, not trained again
#   ... --compare-config FILE                      # --full 8's spec file instead of
#                                                    configs/rlif_vs_rlhf_gpu.py (configs/NAME.py;
#                                                    a spec for arm_push and arm_button_press)
#   ... --compare-set KEY=VALUE                    # --full 8's spec field KEY set to VALUE (pbrl
#                                                    compare --set; repeat it for more): another
#                                                    number of seeds, PEBBLE's label budget, …
#   ... --limit S                                  # every step's timeout is S seconds instead of its
#                                                    own: a step alone in a 10-minute call can have
#                                                    most of it (--full 9 --only pebble_arm_push --limit 540)
#
# Each step runs under its own `timeout`; a step that fails or times out is logged in
# OUT/steps.jsonl and the next one starts. Every result (JSON/CSV/PNG, small files only) is written
# as soon as it exists; checkpoints go to a scratch directory outside OUT (the comparison's, of
# --full 8, to its work directory in OUT, and stay out of the pack). Every JSON names the device,
# the JAX version and the command.
#
# default: 1. PrefPPO vs raw MJX vs GT-PPO steps/s on arm_reach at 4096 and 16384 envs, and what a
#             feedback session costs alone and in the chunk (benchmarks/session_cost.py);
#          2. raw env steps/s of arm_reach and of Brax's own `reacher` (MJX) at 4096 envs;
#          3. GT-PPO calibration of arm_push and arm_pick_place, short budget (2 seeds × 2048 envs,
#             4M env steps per seed).
# --full 1: the time of every phase of a PrefPPO iteration on arm_reach and what a feedback session
#           costs alone and in the chunk (benchmarks/session_cost.py); PrefPPO vs GT-PPO steps/s at
#           the config's 4 seeds × 4096 envs; the same ratios on arm_push at its PrefPPO config's
#           4 seeds × 2048 envs; the phase breakdown at the 4 seeds; last, the GT-PPO calibration
#           at 20M env steps per seed (configs/arm_tasks_gt_ppo_gpu.py: 4 seeds × 2048 envs; ~2 min
#           on an H200, session 26) of arm_pick_place. Its steps' limits add to 950 s, so a
#           10-minute call does not finish them all: use --only (session 26 ran all but
#           session_cost_4seeds; a cut step still leaves its results so far).
# --full 2: the same calibration of push and button; --full 3: of drawer and door.
# --full 4: PrefPPO on arm_push and arm_button_press (configs/arm_tasks_prefppo_gpu.py).
# --full 5: the 16-seed PEBBLE run on arm_reach with GT-SAC beside it and the B-Pref six-teacher ×
#           8-seed table (H100, session 34: 145 s).
# --full 6, --full 7, --full 12, --full 18: the methods table (configs/methods_table_gpu.py): PEBBLE, SURF (6),
#           RUNE, QPA (7), RIME (12), MRN and REED (18) × teachers {oracle, mistake} × 4 seeds on arm_button_press,
#           one sweep each: ~200 s for PEBBLE, RUNE, QPA or RIME on an H100, 65–74 s of it
#           compiling, 263 s for SURF (sessions 34 and 35; in 34 a 180 s limit cut all three of the
#           old part 6).
# --full 8: RLIF vs RLHF (configs/rlif_vs_rlhf_gpu.py, `pbrl compare`), a task per step: arm_push,
#           then arm_button_press — a GT-SAC expert per task graded at 0.5 and 1.0 of its success,
#           RLIF (value, random), HG-DAgger, PEBBLE (oracle, mistake), GT-SAC × 4 seeds; the joined
#           table, success-vs-effort plot and answer.json in OUT/rlif_vs_rlhf after each step. A
#           task fills a call and part of another (--only rlif_vs_rlhf_arm_push, a 555 s limit): an
#           expert (~200 s on an H200) and 9 arms, of which those that differ only in traced fields
#           (teachers, experts) share a program: 4 programs (session 37: a 290 s limit per task cut
#           both before anything finished; session 38: a task in about 1.5 calls with 6 programs).
#           The work directory OUT/rlif_vs_rlhf/work (experts, finished arms; no checkpoints) comes
#           back in results.tgz: unpack it into a carried folder and pass --compare-from to go on.
# --full 9, --full 10: PEBBLE with 2,000 oracle labels and GT-SAC beside it, 4 seeds × 32 envs ×
#           1.02M env steps, 16 SAC updates a step (configs/arm_tasks_pebble_gpu.py), on arm_push (9)
#           and arm_button_press (10): figure 4's SAC half. Each run's limit is 285 s; a cut one
#           keeps its curve so far.
# --full 13: PEBBLE's and GT-SAC's seed scaling on arm_reach (1, 4, 16 seeds × 32 envs), with the
#           matmul FLOP rate the learning reaches at each seed count (steps_per_sec.py's
#           model_tflops_per_s); six programs of ~40 s (PEBBLE) and ~22 s (GT-SAC) to compile on an
#           H100 (session 34: a 300 s limit stopped it before GT-SAC's 16 seeds).
# --full 14: figure 1's session cost and PrefPPO/GT-PPO/raw steps/s at 4096 envs (arm_reach, 1 seed)
#           with XLA's default flags, then with while loops and conditionals captured in command
#           buffers (CUDA graphs: one launch for a whole loop instead of a launch per kernel and a
#           host round trip per trip); each JSON records its XLA_FLAGS. ~540 s (session 35, H200:
#           no gain, PrefPPO 0.66× GT-PPO either way).
# --full 15: compile seconds and steps/s of PrefPPO (arm_reach, 4096 envs) and PEBBLE (4 seeds ×
#           32 envs) with XLA's autotuning (--xla_gpu_autotune_level) at its default and off. ~540 s.
# --full 16: benchmarks/inner_loops.py: the PPO update, the reward fit and SAC updates timed with
#           XLA's FLOP and byte counts of a step (per-leaf and flat Adam), then the fit in bf16.
#           At most 250 s (the first step took 74 s on an H100 in session 35).
# --full 17: figure 1 on arm_reach with B-Pref's own reward schedule (reward_model.fit=epochs: at
#           most 50 passes over the labels a session, stopping above 97 % training accuracy)
#           beside the GPU config's 200 Adam steps a session. steps_per_sec.py starts every
#           window at iteration 0, with few labels, which would flatter a fit that stops early; so
#           these are whole runs of configs/arm_reach_prefppo_gpu.py (1 seed, figure 1's setting,
#           × 4096 envs × 20.48M env steps): GT-PPO, PrefPPO as configured, PrefPPO on B-Pref's
#           schedule, PrefPPO with the reward model in bf16 (reward_model.compute_dtype=bfloat16;
#           its one whole-run check); then the B-Pref-schedule run at the config's 4 seeds, for its
#           learning.
#           Last, benchmarks/whole_run_ratio.py reads each 1-seed run's training loop (first
#           evaluation to last) from its metrics.csv into OUT/fig1/whole_runs.json. Measured
#           (H100, run11_session39/fig1/): 49–70 s a run, compiling included; PrefPPO's loop
#           0.77× GT-PPO's (0.75× on B-Pref's schedule).
# --full 11: figure 1 on arm_reach with the reward model in mixed precision
#           (reward_model.compute_dtype=bfloat16) and in float32, back to back on the same device:
#           a session's cost alone (the fit is 96 % of it in float32, run 3), then PrefPPO vs raw
#           vs GT-PPO steps/s at 4096 and 16384 envs (measured: run5_h100_bf16/); last, PrefPPO on
#           arm_push with the bf16 reward model, part 4's run otherwise (run 6: 0.966 against 0.978).
#
# OUT/results.tgz (every result under OUT, packed after every step unless --tar names another
# file) is what to fetch from a device that returns few files or only shallow ones (the lent
# devices return 8 files at most, none over 2 folders down): a sweep's per-method folders sit 3
# deep (OUT/methods_table/method-pebble/method-pebble/...). Session 34 lost the curves of part 6's
# first call and the B-Pref table's metrics.csv that way, before the tar was the default.
# Every step's results so far are collected (and packed) every GPU_ALL_KEEP_S = 30 s while it runs,
# so a call cut mid-step still returns them.
set -uo pipefail
out=${1:?usage: gpu_all.sh OUT [--full 1..15 | --toy] [--tar FILE] [--only NAME[,NAME]] [--limit S] [--plan]}
shift
part=default
tar_to="$out/results.tgz"
only=""
ran=""
plan=""
planned_s=0
while [ $# -gt 0 ]; do
  case "$1" in
    --full | --tar | --only | --limit | --compare-from | --compare-set | --compare-config)
      [ $# -ge 2 ] || { echo "gpu_all.sh: $1 needs a value" >&2; exit 2; } ;;
  esac
  case "$1" in
    --full) part="full$2"; shift 2 ;;
    --toy) part=toy; shift ;;
    --tar) tar_to="$2"; shift 2 ;;
    --only) only="$2"; shift 2 ;;
    --limit) limit_all="$2"; shift 2 ;;  # unset: each step keeps its own
    --compare-from) compare_from="$2"; shift 2 ;;
    --compare-config)  # a spec file of the repository: a path of plain characters (it goes into `bash -c`)
      [[ "$2" =~ ^configs/[A-Za-z0-9_-]+\.py$ ]] && [ -f "$2" ] || {
        echo "gpu_all.sh: --compare-config takes a spec file under configs/ (configs/NAME.py), got '$2'" >&2
        exit 2
      }
      compare_config="$2"
      shift 2 ;;
    --compare-set)  # one word, nothing a shell would read: it is passed on inside `bash -c`
      [[ "$2" =~ ^[A-Za-z_][A-Za-z0-9_.]*=[A-Za-z0-9_.,:/+-]+$ ]] || {
        echo "gpu_all.sh: --compare-set takes KEY=VALUE (letters, digits and _.,:/+- only), got '$2'" >&2
        exit 2
      }
      compare_sets="${compare_sets:-} $2"
      shift 2 ;;
    --plan) plan=1; shift ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
case "$part" in
  default | toy | full[1-9] | full1[0-8]) ;;
  *) echo "gpu_all.sh: no part ${part#full} (--full takes 1 … 18)" >&2; exit 2 ;;
esac
if [ -n "${compare_sets:-}${compare_config:-}" ] && [ "$part" != full8 ]; then
  echo "gpu_all.sh: --compare-set and --compare-config are for --full 8 (pbrl compare) only" >&2
  exit 2
fi
if [ -n "${limit_all+given}" ] && ! [[ "$limit_all" =~ ^[1-9][0-9]*$ ]]; then
  echo "gpu_all.sh: --limit takes a whole number of seconds ≥ 1, got '$limit_all'" >&2
  exit 2
fi
keep_s=${GPU_ALL_KEEP_S:-30}
if ! [[ "$keep_s" =~ ^[1-9][0-9]*$ ]]; then
  echo "gpu_all.sh: GPU_ALL_KEEP_S must be a whole number of seconds ≥ 1" >&2
  exit 2
fi
if [ -n "${compare_from:-}" ] && ! [ -d "$compare_from" ]; then
  echo "gpu_all.sh: --compare-from $compare_from is not a directory" >&2
  exit 2
fi
if [ -z "$plan" ]; then
  mkdir -p "$out"
  scratch=$(mktemp -d)
fi
py=${PYTHON:-python3}

pack() {
  [ -n "$tar_to" ] || return 0
  local name
  name=$(basename "$tar_to")
  # (the comparison's work directory lives in OUT: its arms' train-state checkpoints stay out).
  # It is packed while runs write it: a file that changes or vanishes meanwhile (tar's exit 1)
  # still leaves a usable pack; only a fatal error (2) keeps the previous one.
  local rc=0
  tar -czf "$tar_to.tmp" --exclude="$name" --exclude="$name.tmp" --exclude=checkpoints --exclude='*.tmp' \
    --warning=no-file-changed --warning=no-file-removed --ignore-failed-read \
    -C "$(dirname "$out")" "$(basename "$out")" || rc=$?
  [ "$rc" -le 1 ] && mv "$tar_to.tmp" "$tar_to"
  return 0
}

# collect: the small result files (json, csv, md, png; checkpoints excluded) of every run directory
# in scratch, copied to the same place under OUT. A run's metrics.csv is rewritten after every
# chunk, so a step cut by its timeout still leaves its curve so far.
collect() {
  (cd "$scratch" && find . -name checkpoints -prune -o -type f -size -5M \( -name '*.json' -o \
    -name '*.csv' -o -name '*.md' -o -name '*.png' \) -print) | while read -r f; do
    mkdir -p "$out/$(dirname "$f")" && cp "$scratch/$f" "$out/$f"
  done
}

# step NAME TIMEOUT_S CMD...: run one step under its timeout (--limit's, if given), record its
# status and wall time, collect and pack the results (also every $keep_s s while it runs).
step() {
  local name=$1 limit=${limit_all:-$2}
  shift 2
  if [ -n "$only" ] && [[ ",$only," != *",$name,"* ]]; then
    return 0
  fi
  ran="$ran,$name"
  if [ -n "$plan" ]; then
    planned_s=$((planned_s + limit))
    printf '%-34s %4d s  %s\n' "$name" "$limit" "$*"
    return 0
  fi
  echo "=== $name (limit ${limit}s): $*"
  local t0 rc keeper
  t0=$(date +%s.%N)
  # While the step runs, collect and pack every $keep_s s, so that a cut of the
  # whole call (not only of this step's timeout) still leaves its results so far.
  rm -f "$scratch/.step_done"
  (for ((i = 1; ; i++)); do
    sleep 1
    [ -e "$scratch/.step_done" ] && break
    (( i % keep_s == 0 )) && { collect; pack; }
  done) &
  keeper=$!
  timeout --signal=TERM --kill-after=10 "$limit" "$@" 2>&1 | tee -a "$out/log.txt"
  rc=${PIPESTATUS[0]}
  touch "$scratch/.step_done"  # the keeper ends within a second, after any copy it is making
  wait "$keeper"
  printf '{"step": "%s", "rc": %d, "wall_s": %s, "limit_s": %d, "command": "%s"}\n' \
    "$name" "$rc" "$(awk "BEGIN {printf \"%.1f\", $(date +%s.%N) - $t0}")" "$limit" "${*//\"/\'}" \
    >> "$out/steps.jsonl"
  collect
  pack
}

# run_copy train|sweep RUN_DIR ARGS...: `pbrl train` / `pbrl sweep` into scratch (checkpoints stay
# there); `step`'s collect then copies its small result files into OUT/RUN_DIR, also after a cut.
run_copy() {
  local command=$1 dir=$2
  shift 2
  $py -m pbrl_jax.cli "$command" --no-progress --out "$scratch/$dir" "$@"
}
train_copy() { run_copy train "$@"; }
sweep_copy() { run_copy sweep "$@"; }
# whole_runs: benchmarks/whole_run_ratio.py on --full 17's 1-seed runs that finished (those with a
# summary.json: a run cut by its timeout leaves a partial metrics.csv only), in the steps' order,
# GT-PPO the reference
whole_runs() {
  local d runs=()
  for d in "$out"/fig1/prefppo_{steps,bf16,epochs}; do [ -f "$d/summary.json" ] && runs+=("$d"); done
  if [ ! -f "$out/fig1/gt_ppo/summary.json" ] || [ ${#runs[@]} -eq 0 ]; then
    echo "whole_runs: GT-PPO or every 1-seed PrefPPO run of OUT/fig1 did not finish" >&2
    return 1
  fi
  $py benchmarks/whole_run_ratio.py "$out/fig1/gt_ppo" "${runs[@]}" --out "$out/fig1/whole_runs.json"
}
# xla_env FLAGS: sets the array xenv to env(1)'s arguments for XLA_FLAGS = the caller's XLA_FLAGS
# and FLAGS joined by single spaces, or to unset it where both are blank (XLA reads a blank
# XLA_FLAGS as a file name and stops at start: session 35 lost a call so)
xla_env() {
  local words
  read -r -a words <<< "${XLA_FLAGS:-} $1"
  if [ ${#words[@]} -gt 0 ]; then xenv=("XLA_FLAGS=${words[*]}"); else xenv=(-u XLA_FLAGS); fi
}
# compare_copy CONFIG ARGS...: `pbrl compare` into its work directory OUT/rlif_vs_rlhf/work (or
# $PBRL_COMPARE_WORK, packed only where it lies in OUT), then copy the joined results' small files
# into OUT/rlif_vs_rlhf. The work directory is packed with OUT (less its checkpoints): its experts
# and finished arms come back from a cut call, and --compare-from seeds the next call's with them
# (a device machine does not outlive the call, so a work directory left on it would be lost:
# session 37 lost 580 s so).
cmp_work=${PBRL_COMPARE_WORK:-$out/rlif_vs_rlhf/work}
compare_copy() {
  local config=$1
  shift
  $py -m pbrl_jax.cli compare "$config" --no-progress --out "$cmp_work" "$@"
  local rc=$?
  mkdir -p "$out/rlif_vs_rlhf"
  cp "$cmp_work"/*.{json,csv,md,png} "$out/rlif_vs_rlhf/" 2>/dev/null
  return $rc
}
export -f run_copy train_copy sweep_copy compare_copy whole_runs
export out scratch py cmp_work

if [ -z "$plan" ] && [ -n "${compare_from:-}" ]; then
  # into an empty work directory only: merging an older copy into a newer one would overwrite
  # its records with stale ones
  if [ -d "$cmp_work" ] && [ -n "$(ls -A "$cmp_work")" ]; then
    echo "gpu_all.sh: --compare-from: the work directory $cmp_work is not empty (a rerun reuses it as it is)" >&2
    exit 2
  fi
  mkdir -p "$cmp_work" && cp -r "$compare_from"/. "$cmp_work"/ \
    && echo "compare work directory seeded from $compare_from" \
    || { echo "gpu_all.sh: --compare-from: could not copy $compare_from into $cmp_work" >&2; exit 2; }
fi
[ -n "$plan" ] || $py -c "import jax; d = jax.devices()[0]; print(d.device_kind, d.platform, jax.__version__)" \
  | tee "$out/device.txt"

case "$part" in
  toy)
    # The machinery at CPU toy sizes (tests/test_gpu_all.py): a benchmark JSON, a training run
    # copied out of scratch, a step over its limit recorded as rc 124 while the next one still runs,
    step env_steps 300 $py benchmarks/env_steps_per_sec.py --num-envs 8 --steps 5 --repeats 1 \
      --tasks point_mass --out "$out/env_steps_per_sec.json"
    # … and what it wrote before the cut (a run's metrics.csv so far) still reaches OUT
    # (and with GPU_ALL_KEEP_S=1, it reaches OUT while the step runs: tests/test_gpu_all.py)
    step over_limit 3 bash -c 'mkdir -p "$scratch/over_limit" && echo partial > "$scratch/over_limit/metrics.csv" && sleep 30'
    # tests/test_cli.py's TINY config: in the suite whichever runs first compiles its programs into
    # the shared compile cache, and the other loads them
    step train_tiny 300 bash -c "train_copy tiny --set env=point_mass num_seeds=2 num_envs=8 episode_length=20 \
      rollout_length=20 total_env_steps=1280 eval_every=4 num_eval_envs=4 'ppo.hidden=(16,16)' \
      ppo.num_minibatches=2 ppo.epochs=2 'reward_model.hidden=(16,16)' reward_model.batch_size=8 \
      reward_model.updates_per_session=5 feedback.budget=12 feedback.queries_per_session=5 \
      feedback.session_every=2 feedback.segment_length=10 feedback.segments_per_iter=8 \
      feedback.pool_capacity=32 feedback.candidates_factor=4 prefppo.pretrain_steps=160 prefppo.knn_samples=32"
    # the comparison's plumbing without training (its spec resolved and printed)
    step compare_spec 120 bash -c "compare_copy configs/rlif_vs_rlhf.py --print-config"
    ;;
  default)
    step steps_per_sec 200 $py benchmarks/steps_per_sec.py --config configs/arm_reach_prefppo_gpu.py \
      --num-envs 4096 16384 --out "$out/steps_per_sec_gpu.json"
    # where PrefPPO's time goes beyond GT-PPO's: a session alone and inside the compiled chunk
    step session_cost 100 $py benchmarks/session_cost.py --config configs/arm_reach_prefppo_gpu.py \
      --num-seeds 1 --repeats 3 --matmul-n 8192 --no-phases --out "$out/session_cost_gpu.json"
    step env_steps_ref 80 $py benchmarks/env_steps_per_sec.py --num-envs 4096 \
      --tasks arm_reach brax:reacher --out "$out/env_steps_per_sec_ref_gpu.json"
    for task in arm_push arm_pick_place; do
      step "calib_short_$task" 100 bash -c "train_copy calib_short/$task --config configs/arm_tasks_gt_ppo_gpu.py \
        --set env=$task num_seeds=2 total_env_steps=4096000 eval_every=10"
    done
    ;;
  full1)
    # where the time goes, phase by phase (issue 13: the throughput goals were missed)
    step session_cost 150 $py benchmarks/session_cost.py --config configs/arm_reach_prefppo_gpu.py \
      --num-seeds 1 --repeats 3 --matmul-n 8192 --out "$out/session_cost_gpu.json"
    # the config's own 4 seeds (H200, session 26: per seed 0.12x raw and 0.56x GT-PPO, below the
    # 1-seed 0.26x and 0.65x: the vmapped seeds do not share the learners' fixed costs as hoped)
    step steps_per_sec_4seeds 120 $py benchmarks/steps_per_sec.py --config configs/arm_reach_prefppo_gpu.py \
      --num-envs 4096 --num-seeds 4 --out "$out/steps_per_sec_4seeds_gpu.json"
    # the same ratios where the physics is not nearly free: arm_push (0.66M raw steps/s at 4096
    # envs against arm_reach's 11.8M), at its PrefPPO config's own 4 seeds × 2048 envs
    step steps_per_sec_arm_push 150 $py benchmarks/steps_per_sec.py --config configs/arm_tasks_prefppo_gpu.py \
      --num-envs 2048 --num-seeds 4 --out "$out/steps_per_sec_arm_push_gpu.json"
    # the phase breakdown at those 4 seeds: which phase grows with the seeds
    step session_cost_4seeds 200 $py benchmarks/session_cost.py --config configs/arm_reach_prefppo_gpu.py \
      --num-seeds 4 --repeats 3 --matmul-n 8192 --out "$out/session_cost_4seeds_gpu.json"
    # last: a cut leaves its curve so far (metrics.csv after every chunk)
    step calib_arm_pick_place 330 bash -c "train_copy calibration/arm_pick_place \
      --config configs/arm_tasks_gt_ppo_gpu.py --set env=arm_pick_place"
    ;;
  full2 | full3)
    pair=$([ "$part" = full2 ] && echo "arm_push arm_button_press" || echo "arm_drawer_open arm_door_open")
    for task in $pair; do
      step "calib_$task" 270 bash -c "train_copy calibration/$task --config configs/arm_tasks_gt_ppo_gpu.py \
        --set env=$task"
    done
    ;;
  full4)
    for task in arm_push arm_button_press; do
      step "prefppo_$task" 280 bash -c "train_copy pbrl/prefppo_$task --config configs/arm_tasks_prefppo_gpu.py \
        --set env=$task"
    done
    ;;
  full5)
    step pebble_16 200 bash -c "train_copy pebble_gpu --config configs/arm_reach_pebble_gpu.py"
    step gt_sac_16 120 bash -c "train_copy gt_sac_gpu --config configs/arm_reach_pebble_gpu.py \
      --set reward_source=ground_truth"
    step bpref_table 240 bash -c "sweep_copy bpref_teachers_gpu --config configs/bpref_teachers.py"
    ;;
  full14)
    # XLA's command buffers (CUDA graphs) also for while loops and conditionals: the fit's 200 Adam
    # steps and PPO's 128 minibatch steps are loops of small kernels that wait on launches at one
    # seed (a session runs at 5–7× a large matmul's time per FLOP). Default flags first, then the
    # same programs with WHILE and CONDITIONAL added to XLA's default command types ("+": added to
    # the defaults, whatever they are in this XLA; an unknown type stops XLA at start).
    cb="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
    for mode in default graphs; do
      flags=$([ "$mode" = graphs ] && echo "$cb" || echo "")
      xla_env "$flags"
      # 79–104 s on an H100 or H200 (session 35: the default one cut at 100 s, the graphs one 104 s)
      step "session_cost_$mode" 130 env "${xenv[@]}" $py benchmarks/session_cost.py \
        --config configs/arm_reach_prefppo_gpu.py --num-seeds 1 --repeats 3 --matmul-n 8192 --no-phases \
        --label "$mode" --out "$out/session_cost_${mode}_gpu.json"
      step "steps_per_sec_$mode" 140 env "${xenv[@]}" $py benchmarks/steps_per_sec.py \
        --config configs/arm_reach_prefppo_gpu.py --num-envs 4096 --out "$out/steps_per_sec_${mode}_gpu.json"
    done
    ;;
  full17)
    fig1="--config configs/arm_reach_prefppo_gpu.py"
    # 49-70 s a run on an H100 (run 11), compiling included
    step fig1_gt_ppo 100 bash -c "train_copy fig1/gt_ppo $fig1 --set num_seeds=1 reward_source=ground_truth"
    step fig1_prefppo_steps 100 bash -c "train_copy fig1/prefppo_steps $fig1 --set num_seeds=1"
    step fig1_prefppo_bf16 100 bash -c "train_copy fig1/prefppo_bf16 $fig1 --set num_seeds=1 \
      reward_model.compute_dtype=bfloat16"
    step fig1_prefppo_epochs 100 bash -c "train_copy fig1/prefppo_epochs $fig1 --set num_seeds=1 \
      reward_model.fit=epochs"
    step fig1_prefppo_epochs_4seeds 100 bash -c "train_copy fig1/prefppo_epochs_4seeds $fig1 \
      --set reward_model.fit=epochs"
    # the loop times and ratios of the 1-seed runs (host only, from their metrics.csv)
    step fig1_whole_runs 20 bash -c whole_runs
    ;;
  full16)
    # the learners' inner loops with XLA's FLOP and byte counts, then the fit again with the
    # reward model in bf16: if the float32 fit is bound by moving its activations (session 35:
    # 0.50 GB a step at half the HBM bandwidth), bf16 should roughly halve both its bytes and its
    # time
    step inner_loops 150 $py benchmarks/inner_loops.py --gpu --repeats 10 --matmul-n 8192 \
      --out "$out/inner_loops_gpu.json"
    step inner_loops_bf16_fit 100 $py benchmarks/inner_loops.py --gpu --repeats 10 --matmul-n 8192 \
      --loops reward_fit --set reward_model.compute_dtype=bfloat16 --out "$out/inner_loops_bf16_fit_gpu.json"
    ;;
  full15)
    # compile time against run time with XLA's GEMM/fusion autotuning off (autotune level 0; the
    # default is 4): the methods table's sweeps spend a third of their ~200 s compiling
    for mode in default noautotune; do
      flags=$([ "$mode" = noautotune ] && echo "--xla_gpu_autotune_level=0" || echo "")
      xla_env "$flags"
      step "steps_per_sec_$mode" 150 env "${xenv[@]}" $py benchmarks/steps_per_sec.py \
        --config configs/arm_reach_prefppo_gpu.py --num-envs 4096 --out "$out/steps_per_sec_${mode}_gpu.json"
      step "pebble_steps_per_sec_$mode" 120 env "${xenv[@]}" $py benchmarks/steps_per_sec.py \
        --config configs/arm_reach_pebble_gpu.py --num-seeds 4 --iters 40 --repeats 2 \
        --reward-sources learned --out "$out/pebble_steps_per_sec_${mode}_gpu.json"
    done
    ;;
  full13)
    # PEBBLE's rows first (each of its programs compiles for ~40 s on an H100)
    step pebble_scaling 540 $py benchmarks/steps_per_sec.py --config configs/arm_reach_pebble_gpu.py \
      --num-seeds 1 4 16 --iters 40 --repeats 1 --reward-sources learned ground_truth \
      --out "$out/pebble_steps_per_sec_gpu.json"
    ;;
  full6 | full7 | full12 | full18)
    case "$part" in full6) methods="pebble surf" ;; full7) methods="rune qpa" ;; full18) methods="mrn reed" ;;
      *) methods=rime ;; esac
    for m in $methods; do
      # steps on an H100 (sessions 34, 35): PEBBLE and RUNE ~200 s, QPA 203 s, RIME 199 s,
      # SURF 263 s
      case $m in surf) limit=310 ;; *) limit=240 ;; esac
      step "methods_$m" "$limit" bash -c "sweep_copy methods_table/method-$m --config configs/methods_table_gpu.py \
        --grid method=$m teacher=oracle,mistake --seeds 4"
    done
    ;;
  full8)
    spec_file=${compare_config:-configs/rlif_vs_rlhf_gpu.py}
    for task in arm_push arm_button_press; do
      step "rlif_vs_rlhf_$task" 555 bash -c "compare_copy $spec_file --tasks $task${compare_sets:+ --set$compare_sets}"
    done
    ;;
  full9 | full10)
    task=$([ "$part" = full9 ] && echo arm_push || echo arm_button_press)
    step "pebble_$task" 285 bash -c "train_copy pbrl/pebble_$task --config configs/arm_tasks_pebble_gpu.py \
      --set env=$task"
    step "gt_sac_$task" 285 bash -c "train_copy pbrl/gt_sac_$task --config configs/arm_tasks_pebble_gpu.py \
      --set env=$task reward_source=ground_truth"
    ;;
  full11)
    for dt in float32 bfloat16; do
      step "session_cost_$dt" 100 $py benchmarks/session_cost.py --config configs/arm_reach_prefppo_gpu.py \
        --num-seeds 1 --repeats 3 --matmul-n 8192 --no-phases --label "$dt" \
        --set reward_model.compute_dtype=$dt --out "$out/session_cost_${dt}_gpu.json"
    done
    for dt in float32 bfloat16; do
      step "steps_per_sec_$dt" 200 $py benchmarks/steps_per_sec.py --config configs/arm_reach_prefppo_gpu.py \
        --num-envs 4096 16384 --set reward_model.compute_dtype=$dt --out "$out/steps_per_sec_${dt}_gpu.json"
    done
    # does PrefPPO learn as well with it? the same run as part 4's (float32: 0.978 on an H200)
    step prefppo_arm_push_bfloat16 280 bash -c "train_copy pbrl/prefppo_arm_push_bfloat16 \
      --config configs/arm_tasks_prefppo_gpu.py --set env=arm_push reward_model.compute_dtype=bfloat16"
    ;;
esac
if [ -n "$plan" ]; then
  echo "part $part: at most $planned_s s of steps (plus the machine's start and the installs)"
else
  rm -rf "$scratch"
  pack
fi
for name in ${only//,/ }; do  # a name no step of this part has: say so, not a silent no-op
  if [[ "$ran," != *",$name,"* ]]; then
    echo "gpu_all.sh: part $part has no step named $name (see the steps it runs above)" >&2
    exit 2
  fi
done
[ -n "$plan" ] || echo "done: $out"
