#!/usr/bin/env bash
# One device command: the GPU benchmark rows (benchmarks/gpu_bench.sh, BENCH=0 skips them), then a
# checkpointed slice of a search (SEARCH=config, default the 26-speed w sweep), packed into $OUT as soon as the search stops so it comes
# back even if a later stage is cut. At most 8 files come back, so the benchmark JSONs travel as bench.tgz.
# Usage (on the device, repo root, carrying .whl and, if present, .jax_cache_gpu and results/paper/w_sweep):
#   bash benchmarks/gpu_session.sh [w_sweep_minutes (default 3; 0 = none)]
# RESUME=1 continues a carried results/<name> (checkpoints; a search with no checkpoint starts afresh);
# OVERWRITE=1 replaces it; POP=n sets the population; OUTNAME=name writes results/name (one search only).
source experiments/device_setup.sh || exit 1
W_MIN=${1:-3}
if [ "${BENCH:-1}" != 0 ]; then
  B=benchmarks/bench_step.py; C="--cache-dir .jax_cache_gpu --no-mujoco --steps 500 --repeats 3"
  {
  stage 35 cmujoco $B --mujoco-only --steps 500 --repeats 3 --label "device host CPU"
  stage 110 planar_u1 $B --backend planar --batches 64,1088,4096,16384,65536 --unroll 1 $C --label "gpu planar"
  stage 60 mjx_u1 $B --backend mjx --batches 1088,16384 --unroll 1 $C --label "gpu mjx"
  stage 40 planar_u4 $B --backend planar --batches 4096 --unroll 4 $C --label "gpu planar unroll 4"
  XLA_FLAGS="--xla_gpu_enable_command_buffer=" stage 35 planar_nocb $B --backend planar --batches 4096 \
    --unroll 1 $C --label "gpu planar, command buffers off"
  stage 45 kernels $B --count-kernels --backend planar --profile-batch 1088 --cache-dir .jax_cache_gpu \
    --no-mujoco --label "kernels planar"
  } 2>&1 | tee "$OUT/bench_log.txt"
  # one archive: at most 8 files come back from a device command
  (cd "$OUT" && tar czf bench.tgz ./*.json bench_log.txt && rm -f ./*.json bench_log.txt)
fi
# SEARCH is one config (run for W_MIN minutes) or a chain "name:minutes name:minutes ...", run in order
# in this one command (a later search may start from an earlier one's result, e.g. dc_table from the
# K_search just continued); each comes back as $OUT/<name>.tgz with its log inside, packed as soon as it
# stops. An item is name:minutes[:population[:out]] (out: results/<out> instead of results/<name>); items joined by "+" run at the same time on the one GPU
# (a K or dc search's batch of a few hundred rollouts leaves most of an H100 idle), and the next stage
# starts when all of them have stopped. --max-minutes stops a search checkpointed; the outer timeout is a
# backstop (compile + one generation). Minutes must be integers.
run_search() {
  local S=$1 MIN=$2 P=${3:-$POP} O=${4:-${OUTNAME:-$1}}
  local D=results/$O L=logs/$O.log  # logs/ is git-ignored
  mkdir -p logs
  timeout $(( MIN * 60 + 80 )) python3 -m experiments.cli run "$S" --out "$D" ${RESUME:+--resume} \
    ${OVERWRITE:+--overwrite} ${P:+--population $P} --max-minutes "$MIN" 2>&1 \
    | grep -v "Failed to import warp" > "$L"
  echo "$S rc=${PIPESTATUS[0]}"; tail -n 15 "$L"
  tar czf "$OUT/$O.tgz" "$D" "$L" 2>/dev/null
}
if [ "$W_MIN" != 0 ]; then
  for stage_items in ${SEARCH:-w_sweep}; do
    for item in ${stage_items//+/ }; do
      IFS=: read -r name min pop out <<< "$item"
      run_search "$name" "${min:-$W_MIN}" "$pop" "$out" &
    done
    wait
  done
fi
tar czf "$OUT/jax_cache_gpu.tgz" .jax_cache_gpu 2>/dev/null; ls -la "$OUT"
