#!/usr/bin/env bash
# The fused kernel's threads per block on the card at the sweep's batch (4992 = pop 64 x 26 speeds x 3
# courses: 78 blocks of 64 threads leave most of an H100's 132 SMs idle), against 64 threads and the JAX
# planar step in the same run. An `sh:` item of benchmarks/gpu_paper.sh (the card to itself); files in $SH_OUT.
W=results/paper/runner_3ms/best_w.json; B=benchmarks/bench_step.py
C="--steps 500 --repeats 3 --no-mujoco --cache-dir .jax_cache_gpu --w $W"
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader
for t in 32 64; do
  python3 $B --backend fused --fused-target gpu --fused-threads $t --batches 4992 $C \
    --label "gpu fused numba-cuda, $t threads/block" --out "$SH_OUT/fused_gpu_t$t.json" 2>&1 | grep -v "Failed to import" | tail -n 4
done
python3 $B --backend planar --batches 4992 $C --label "gpu planar jax (float32 dots)" --out "$SH_OUT/planar_gpu.json" \
  2>&1 | grep -v "Failed to import" | tail -n 4
