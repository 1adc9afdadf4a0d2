#!/usr/bin/env bash
# One device visit that uses both halves of the machine at once: its many-core host CPU (the fused kernel,
# JAX on the CPU) and its GPU (the JAX step, or the fused kernel under numba-cuda). Two plans run side by
# side; the items of one plan run in order. Each item's folder and log come back as $OUT/<item>.tgz as soon
# as it stops (at most 8 files come back: at most 7 items in all).
# Usage (on the device, repo root, carrying .whl and the paper-budget folder PB):
#   bash benchmarks/gpu_paper.sh 'CPU ITEMS' 'GPU ITEMS'
# An item, its fields joined by ':':
#   stage:NAME:MIN[:BUDGET[:OUTDIR]]  `neuromech reproduce --stage NAME --budget BUDGET (paper) --resume
#                                     --out OUTDIR (PB) --max-minutes MIN`, on the fused kernel (CPU plan) or
#                                     the JAX step (GPU plan); an unfinished stage continues from its checkpoints
#   gen:CONFIG:BACKEND:G              `neuromech run CONFIG --backend BACKEND --generations G` into a scratch
#                                     folder: generation wall times (history.csv wall_s) on this implementation
#   robust:NAME,NAME:MIN[:BUDGET[:OUTDIR]]  the robustness stage for only these results (the same commands and
#                                     robustness_input.json: a later `reproduce --stage robustness --resume` skips
#                                     them); no stage.json is written
#   run:CONFIG:MIN[:POP]              `neuromech run CONFIG --max-minutes MIN` into results/beyond/CONFIG_gpu
#                                     (--resume where one was carried)
#   wait:NAME:MIN                     wait until the other plan's stage NAME is done (PB/NAME/stage.json's status),
#                                     at most MIN minutes: a GPU stage that reads a CPU stage's folder
#   sh:SCRIPT:MIN                     `bash benchmarks/SCRIPT.sh` (at most MIN minutes), its files written to
#                                     $SH_OUT (e.g. a benchmark run alone on the card before the searches)
# Items joined by '+' (each a whole item, kind first) run at the same time; ';' separates the steps of a plan.
# e.g. bash benchmarks/gpu_paper.sh 'stage:runner_3ms:7' 'gen:K_search:planar:2;run:human_wide:4+run:human_default:4'
# NEUROMECH_COMMIT=<sha> names the commit sent: a .git that came with the tree is set aside (it can be an
# older one), so that provenance.json records the code that ran (experiments/store/provenance.py)
[ -n "$NEUROMECH_COMMIT" ] && [ -d .git ] && mv .git /tmp/git_set_aside
source experiments/device_setup.sh || exit 1
PB=${PB:-results/paper_budget}; CPU_THREADS=${CPU_THREADS:-12}
mkdir -p logs
lscpu | grep -m1 "Model name"
item() {  # PLAN ITEM: one item, packed into $OUT/<name>.tgz when it stops
  local plan=$1 kind name min a b; IFS=: read -r kind name min a b <<< "$2"
  local tag="${plan}_${kind}_${name}" dir
  case $kind in
    stage) local step=fused; [ "$plan" = gpu ] && step=jax; dir=${b:-$PB}/$name
      timeout $(( ${min%.*} * 60 + 120 )) python3 -m experiments.cli reproduce --stage "$name" --budget "${a:-paper}" \
        --step "$step" --out "${b:-$PB}" --resume --max-minutes "$min" > "logs/$tag.log" 2>&1 ;;
    gen) dir=/tmp/gen_${plan}_${name}_$min; tag="${plan}_gen_${name}_$min"
      timeout 240 python3 -m experiments.cli run "$name" --backend "$min" --generations "$a" --out "$dir" \
        --overwrite > "logs/$tag.log" 2>&1 ;;
    robust) dir=${b:-results/paper}/robustness; tag="${plan}_robust"
      timeout $(( ${min%.*} * 60 + 60 )) python3 -c "import sys; from pathlib import Path
from experiments.paper import spec, stages
pipe, out = spec.load().on_step('${a:-cpu}', 'fused'), Path('${b:-results/paper}')
names = '$name'.split(',')
stages.run_robustness(pipe, pipe.stage('robustness'), '${a:-cpu}', out, {n: out / n for n in names}, resume=True)" \
        > "logs/$tag.log" 2>&1 ;;
    run) dir=results/beyond/${name}_gpu; local res=; [ -d "$dir/checkpoints" ] && res=--resume
      timeout $(( ${min%.*} * 60 + 120 )) python3 -m experiments.cli run "$name" --out "$dir" $res \
        ${a:+--population $a} --max-minutes "$min" > "logs/$tag.log" 2>&1 ;;
    wait) dir=${PB}/$name/stage.json; local t=0  # a stopped stage writes stage.json too: "status": "stopped"
      done_() { grep -q '"status": "done"' "$dir" 2>/dev/null; }
      while ! done_ && [ $t -lt $(( ${min%.*} * 60 )) ]; do sleep 10; t=$(( t + 10 )); done
      echo "== ${tag}: $(done_ && echo "$name finished" || echo "$name not finished") after ${t} s"; return 0 ;;
    sh) dir=/tmp/sh_$name; mkdir -p "$dir"
      SH_OUT=$dir timeout $(( ${min%.*} * 60 )) bash "benchmarks/$name.sh" > "logs/$tag.log" 2>&1 ;;
    *) echo "gpu_paper: unknown item $2"; return 1 ;;
  esac
  echo "== $tag rc=$?"; grep -v "Failed to import warp" "logs/$tag.log" | tail -n 6
  tar czf "$OUT/$tag.tgz" "$dir" "logs/$tag.log" 2>/dev/null
}
plan() {  # PLAN 'ITEMS': the items in order; '+' runs items at the same time
  local p=$1 seq
  IFS=';' read -ra seq <<< "$2"
  for s in "${seq[@]}"; do
    for it in ${s//+/ }; do item "$p" "$it" & done
    wait
  done
}
# CPU_CORES / GPU_CORES (taskset lists, e.g. 2-15 and 0-1): keep the GPU plan's launching thread off the cores
# the CPU plan fills (a loaded host slowed the JAX step's w_sweep generation from 6.5 to 8 s on an H100)
( export JAX_PLATFORMS=cpu NEUROMECH_FUSED_TARGET=cpu NUMBA_NUM_THREADS=$CPU_THREADS
  ${CPU_CORES:+taskset -c $CPU_CORES} bash -c "$(declare -f item plan); PB=$PB OUT=$OUT; plan cpu '$1'" ) &
( ${GPU_CORES:+taskset -c $GPU_CORES} bash -c "$(declare -f item plan); PB=$PB OUT=$OUT; plan gpu '$2'" ) &
wait
ls -la "$OUT"
