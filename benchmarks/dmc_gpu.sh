#!/usr/bin/env bash
# The DeepMind Control Suite reproduction runs on one GPU (issue 42), cut-proof:
#
#   bash benchmarks/dmc_gpu.sh OUT probe          # SAC update rate at B-Pref's sizes (1 / 5 / 30 runs)
#   bash benchmarks/dmc_gpu.sh OUT compile        # compile seconds by program of the two GPU arm
#                                                 # configs, XLA's autotuning on and off (~6 min)
#   bash benchmarks/dmc_gpu.sh OUT resets         # reset states drawn every unroll vs once an episode (~3 min)
#   bash benchmarks/dmc_gpu.sh OUT carry          # the envs' physics-only carry vs full_state=True (~4 min)
#   bash benchmarks/dmc_gpu.sh OUT cmdbuf         # env step and GT-SAC iteration with XLA's command buffers
#                                                 # for loops vs its defaults (~9 min at most)
#   bash benchmarks/dmc_gpu.sh OUT walker STEPS   # walker_walk: GT-SAC and PEBBLE with the oracle, 5 seeds
#                                                 # each, STEPS env steps a seed
#   bash benchmarks/dmc_gpu.sh OUT cheetah_dtypes STEPS  # cheetah_run GT-SAC, 5 seeds, float32 and
#                                                 # bf16 SAC networks (DMC_ONLY=float32 | bfloat16)
#   bash benchmarks/dmc_gpu.sh OUT prefppo STEPS  # B-Pref's PrefPPO with the oracle, 5 seeds
#   bash benchmarks/dmc_gpu.sh OUT teachers STEPS # PEBBLE with B-Pref's six teachers × 5 seeds (one program)
#   bash benchmarks/dmc_gpu.sh OUT methods STEPS  # walker_walk at the methods' budgets: PEBBLE at 100
#                                                 # labels, SURF, QPA, MRN (100), RUNE (1,000), RIME
#                                                 # (ε 0.3), REED (50, 500); PEBBLE at REED's budgets
#                                                 # (pebble_50, pebble_500)
#   ... --limit S                                 # each step's timeout (default: the step's own)
#   DMC_ONLY="pebble_100 surf_100" bash ... methods STEPS   # only those sweeps of the methods part
#   DMC_SET="sac.compute_dtype=bfloat16" bash ... # extra --set overrides for every run of the call
#   DMC_CKPT=2 bash benchmarks/dmc_gpu.sh ...     # a run longer than one call: checkpoint every 2
#                                                 # chunks (20k steps), and a step whose run directory
#                                                 # already holds a checkpoint resumes it (`pbrl sweep
#                                                 # --resume`) instead of starting again: the same
#                                                 # command in back-to-back calls on one warm machine
#                                                 # (the checkpoints stay in DMC_WORK there) continues
#                                                 # a 500k run where the last call's limit cut it
#   DMC_ENVS=10 bash benchmarks/dmc_gpu.sh ...    # N envs a seed, N updates per vector step: still one
#                                                 # SAC update per transition and 50 transitions (then 50
#                                                 # updates) an iteration, but 1/N of the env-step
#                                                 # latency (a stated deviation from B-Pref's one env)
#
# Each step runs under its own `timeout`; its log and run directory go to a scratch directory,
# and after every step the scratch directory (without checkpoints) is packed into
# OUT/dmc.tgz, so a cut call still brings back what finished and the curves so far (metrics.csv is
# written every evaluation). OUT/steps.jsonl lists each step's exit code and seconds.
set -u
out=$1; part=$2; steps=${3:-100000}
limit=""
[ "${4:-}" = "--limit" ] && limit=$5
py=${PYTHON:-python3}
work=${DMC_WORK:-/tmp/dmc_work}
mkdir -p "$out" "$work"
pack() { tar czf "$out/dmc.tgz" --exclude=checkpoints -C "$(dirname "$work")" "$(basename "$work")"; }
step() {  # step NAME LIMIT COMMAND...
  local name=$1 lim=${limit:-$2}; shift 2
  local t0; t0=$(date +%s)
  echo "== $(date -u +%FT%TZ): $*" >> "$work/$name.log"  # appended: a resumed step keeps its first log
  timeout "$lim" "$@" >> "$work/$name.log" 2>&1
  local rc=$?
  echo "{\"step\": \"$name\", \"rc\": $rc, \"s\": $(( $(date +%s) - t0 )), \"limit_s\": $lim}" | tee -a "$out/steps.jsonl"
  pack
}
ckpt=${DMC_CKPT:-0}
sweep() {  # sweep NAME LIMIT CONFIG "EXTRA KEY=VALUE ..." ARGS...
  local name=$1 lim=$2 config=$3 extra=$4; shift 4
  if [ "$ckpt" -gt 0 ] && compgen -G "$work/$name/checkpoints/*" > /dev/null; then
    # a checkpoint of an earlier call's run of this step: continue it (config, grid, seeds from it)
    step "$name" "$lim" $py -m pbrl_jax.cli sweep --resume "$work/$name" --no-progress
    return
  fi
  local sets="total_env_steps=$steps sac.buffer_capacity=$steps checkpoint_every=$ckpt $fast ${DMC_SET:-} $extra"
  # the labels the shortened run's sessions can ask (the paper's budget when the run is full length)
  local budget
  # shellcheck disable=SC2086  # $sets: words on purpose
  budget=$($py benchmarks/fit_budget.py "$config" $sets) || { echo "{\"step\": \"$name\", \"rc\": \"no budget fits\"}" | tee -a "$out/steps.jsonl"; return; }
  # shellcheck disable=SC2086
  step "$name" "$lim" $py -m pbrl_jax.cli sweep --config "$config" --no-progress --out "$work/$name" "$@" \
    --set $sets $budget
}
envs=${DMC_ENVS:-1}
# the same iteration as B-Pref's one env (50 transitions, then 50 updates), collected by N envs in
# 50/N steps; the query window the same 100 episodes (100,000 transitions) in rows of N envs
[ "$envs" -gt 1 ] && fast="num_envs=$envs sac.utd=$envs rollout_length=$(( 50 / envs )) feedback.query_window=$(( 100000 / envs ))" || fast=""
want() { [ -z "${DMC_ONLY:-}" ] || [[ " $DMC_ONLY " == *" $1 "* ]]; }
teachers=oracle,stochastic,myopic,mistake,skip,equal
case "$part" in
  probe)
    step sac_update_rate 240 $py benchmarks/sac_update_rate.py --runs 1 5 30 --precisions default --dtypes float32 bfloat16 \
      --updates 50 --repeats 2 --out "$work/sac_update_rate.json" ;;
  walker)
    sweep walker_gt_sac 170 configs/dmc/walker_walk_sac.py "" --seeds 5
    sweep walker_pebble_oracle 250 configs/dmc/walker_walk_pebble.py "" --seeds 5 ;;
  gtsac)  # GT-SAC alone, 5 seeds
    sweep walker_gt_sac ${limit:-570} configs/dmc/walker_walk_sac.py "" --seeds 5 ;;
  cheetah_dtypes)  # GT-SAC on cheetah_run, 5 seeds, float32 then bf16 SAC networks (issue 45's second
                   # task for a bf16 default); DMC_ONLY="float32" or "bfloat16" runs one of them
    for dtype in float32 bfloat16; do
      want $dtype && sweep "cheetah_gt_sac_$dtype" ${limit:-570} configs/dmc/cheetah_run_sac.py \
        "sac.compute_dtype=$dtype" --seeds 5
    done
    true ;;
  pebble)  # PEBBLE with the oracle alone, 5 seeds, the budget scaled to the run's sessions
    sweep walker_pebble_oracle ${limit:-570} configs/dmc/walker_walk_pebble.py \
      "feedback.budget=$(( (steps - 10000 + 19999) / 20000 * 100 ))" --seeds 5 ;;
  pair|trio)  # GT-SAC and PEBBLE with the oracle (trio: and the mistake teacher) side by side, one
              # process each on one GPU (each is bound by the latency of one env's MJX step, so they
              # overlap), each with a share of the GPU's memory; the budget scaled to the run's sessions
    t0=$(date +%s)
    budget="feedback.budget=$(( (steps - 10000 + 19999) / 20000 * 100 ))"
    export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
    ( sweep walker_gt_sac ${limit:-470} configs/dmc/walker_walk_sac.py "" --seeds 5 ) &
    ( sweep walker_pebble_oracle ${limit:-470} configs/dmc/walker_walk_pebble.py "$budget" --seeds 5 ) &
    [ "$part" = trio ] && ( sweep walker_pebble_mistake ${limit:-470} configs/dmc/walker_walk_pebble.py \
        "$budget teacher.eps_mistake=0.1" --seeds 5 ) &
    wait
    echo "{\"step\": \"pair\", \"s\": $(( $(date +%s) - t0 ))}" >> "$out/steps.jsonl"; pack ;;
  prefppo)  # B-Pref's PrefPPO (32 envs × 500 steps an iteration), 5 seeds; budget: 100 a session
            # every 16k steps after the 32k pre-training steps, at most 1,000
    n=$(( (steps - 32000) / 16000 )); [ $n -gt 10 ] && n=10
    step walker_prefppo ${limit:-570} $py -m pbrl_jax.cli sweep --config configs/dmc/walker_walk_prefppo.py \
      --no-progress --out "$work/walker_prefppo" --seeds 5 --set total_env_steps="$steps" checkpoint_every=0 \
      feedback.budget=$(( n * 100 )) ${DMC_SET:-} ;;
  compile)  # issue 45: compile seconds by program of the GPU configs, with XLA's autotuning (its
            # default) and without (--xla_gpu_autotune_level=0): is autotuning the GPU's extra compile?
    for cfg in arm_reach_prefppo_gpu arm_reach_pebble_gpu; do
      step "compile_$cfg" 150 $py benchmarks/compile_s.py --config "configs/$cfg.py" --skip-parallel \
        --out "$work/compile_$cfg.json"
      XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0" step "compile_${cfg}_autotune0" 150 \
        $py benchmarks/compile_s.py --config "configs/$cfg.py" --skip-parallel --out "$work/compile_${cfg}_autotune0.json"
    done ;;
  resets)  # what drawing reset states every unroll costs against once an episode (fresh_per_episode),
           # GT-SAC at B-Pref's sizes, 5 seeds × 10 envs, cheetah_run and walker_walk
    step fresh_resets 300 $py benchmarks/fresh_resets.py --gpu-sizes --seeds 5 --iters 40 --repeats 3 \
      --out "$work/fresh_resets.json" ;;
  carry)  # compile and iteration seconds of GT-SAC with the physics state carried vs the full mjx.Data
    step carried_state 360 $py benchmarks/carried_state.py --gpu-sizes --seeds 5 --iters 40 --repeats 3 \
      --out "$work/carried_state.json" ;;
  cmdbuf)  # is the MJX step's latency the host's turn at every while loop (MJX's solver, the scans)?
           # The env step alone (10 and 50 envs) and GT-SAC's iteration at B-Pref's sizes, with XLA's
           # defaults and with loops as CUDA-graph conditional nodes (command buffers)
    cb="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
    for mode in default graphs; do
      # the caller's XLA_FLAGS joined with the mode's, never a blank XLA_FLAGS (XLA stops on one)
      read -r -a words <<< "${XLA_FLAGS:-} $([ $mode = graphs ] && echo "$cb")"
      if [ ${#words[@]} -gt 0 ]; then xenv=("XLA_FLAGS=${words[*]}"); else xenv=(-u XLA_FLAGS); fi
      step "env_steps_$mode" 150 env "${xenv[@]}" $py benchmarks/env_steps_per_sec.py --num-envs 10 50 \
        --steps 200 --repeats 2 --tasks dmc_walker_walk dmc_cheetah_run --out "$work/env_steps_$mode.json"
      step "iteration_$mode" 200 env "${xenv[@]}" $py benchmarks/fresh_resets.py --gpu-sizes \
        --tasks dmc_walker_walk --seeds 5 --iters 30 --repeats 2 --out "$work/iteration_$mode.json"
    done ;;
  envsteps)
    step env_steps_per_sec 80 $py benchmarks/env_steps_per_sec.py --num-envs 1 32 1024 --steps 100 --repeats 2 \
      --tasks dmc_walker_walk --out "$work/env_steps_per_sec.json" ;;
  teachers)
    sweep walker_pebble_teachers 540 configs/dmc/walker_walk_pebble.py "" --seeds 5 --grid teacher=$teachers ;;
  methods)  # DMC_ONLY="pebble_100 surf_100" runs only those (in this order of the list below)
    want pebble_100 && sweep walker_pebble_100 150 configs/dmc/walker_walk_pebble_100.py "" --seeds 5
    want surf_100 && sweep walker_surf_100 150 configs/dmc/walker_walk_surf.py "" --seeds 5
    # QPA's window is 10 episodes (10,000 transitions): 10,000 / N steps of each of N envs (run 15
    # left it at 10,000 per env, i.e. 100 episodes: PEBBLE's whole query window)
    want qpa_100 && sweep walker_qpa_100 150 configs/dmc/walker_walk_qpa.py "qpa.window=$(( 10000 / envs ))" --seeds 5
    want rune && sweep walker_rune 150 configs/dmc/walker_walk_rune.py "" --seeds 5
    want rime_mistake && sweep walker_rime_mistake 150 configs/dmc/walker_walk_rime.py "" --seeds 5
    want pebble_mistake && sweep walker_pebble_mistake 150 configs/dmc/walker_walk_pebble.py "teacher.eps_mistake=0.3" --seeds 5
    want mrn_100 && sweep walker_mrn_100 150 configs/dmc/walker_walk_mrn.py "" --seeds 5
    want reed_50 && sweep walker_reed_50 150 configs/dmc/walker_walk_reed_50.py "" --seeds 5
    want reed_500 && sweep walker_reed_500 150 configs/dmc/walker_walk_reed_500.py "" --seeds 5
    # REED's baselines: PEBBLE at REED's two budgets and sessions (5 and 50 labels a session)
    want pebble_50 && sweep walker_pebble_50 150 configs/dmc/walker_walk_pebble_100.py \
      "feedback.budget=50 feedback.queries_per_session=5" --seeds 5
    want pebble_500 && sweep walker_pebble_500 150 configs/dmc/walker_walk_pebble.py \
      "feedback.budget=500 feedback.queries_per_session=50" --seeds 5
    true ;;  # the call succeeded though the last sweep was not wanted (steps.jsonl has each step's rc)
  *) echo "unknown part $part (probe | compile | resets | carry | cmdbuf | envsteps | walker | gtsac | cheetah_dtypes | pebble | prefppo | pair | trio | teachers | methods)"; exit 2 ;;
esac
