#!/usr/bin/env bash
# One device command: the 3.0 m/s staging (w_3ms_stage1, flat) and then w_3ms_rough (3 courses) seeded by
# it, each a checkpointed --max-minutes slice packed into $OUT as soon as it stops, then the short GPU
# benchmark rows. At most 8 files come back.
# Usage (on the device, repo root, carrying .whl): bash benchmarks/gpu_search.sh [stage1_min] [rough_min] [population]
source experiments/device_setup.sh || exit 1
S1=${1:-3}; RO=${2:-3}; POP=${3:-128}
run() { local cfg=$1 out=$2 min=$3; shift 3
  timeout $(( min * 60 + 90 )) python3 -m experiments.cli run "$cfg" --out "$out" --max-minutes "$min" \
    --population "$POP" "$@" 2>&1 | grep -v "Failed to import" > "$OUT/$cfg.log"
  echo "$cfg rc=${PIPESTATUS[0]}"; tail -n 4 "$OUT/$cfg.log"; }
rm -rf results/paper/staging
run w_3ms_stage1 results/paper/staging "$S1"
tar czf "$OUT/w_3ms_stage1.tgz" results/paper/staging
run w_3ms_rough results/w_3ms_rough_gpu "$RO"
tar czf "$OUT/w_3ms_rough.tgz" results/w_3ms_rough_gpu
B=benchmarks/bench_step.py
timeout 60 python3 $B --backend planar --batches 1088,16384,65536 --steps 500 --repeats 3 --no-mujoco \
  --cache-dir .jax_cache_gpu --label "gpu planar" --out "$OUT/bench_planar.json" 2>&1 | grep -v "Failed to import" | tail -n 12
timeout 30 python3 $B --mujoco-only --steps 500 --repeats 3 --label "device host CPU" --out "$OUT/bench_cmujoco.json" \
  2>&1 | tail -n 8
ls -la "$OUT"
