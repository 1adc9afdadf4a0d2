#!/usr/bin/env bash
# One device command: the GPU benchmark rows of benchmarks/RESULTS.md (both skeleton backends, batch 64 ..
# 65536, unroll 1 and 4, XLA command buffers on and off, kernels per scan step) and C MuJoCo's
# skeleton-only rollout on the host's cores as the baseline, in one run. At most 8 files come back:
# bench.tgz (one JSON per stage and the combined log) and the compile cache. Each stage has its own timeout so
# one slow compile cannot eat the others; the budgets add up to < 600 s with the setup.
# Usage (on the device, repo root, carrying .whl): bash benchmarks/gpu_bench.sh
source experiments/device_setup.sh || exit 1
B=benchmarks/bench_step.py; C="--cache-dir .jax_cache_gpu --no-mujoco --steps 500 --repeats 3"
{
stage 45 cmujoco $B --mujoco-only --steps 500 --repeats 3 --label "device host CPU"
stage 160 planar_u1 $B --backend planar --batches 64,1088,4096,16384,65536 --unroll 1 $C --label "gpu planar"
stage 150 mjx_u1 $B --backend mjx --batches 64,1088,4096,16384,65536 --unroll 1 $C --label "gpu mjx"
stage 70 planar_u4 $B --backend planar --batches 1088,16384,65536 --unroll 4 $C --label "gpu planar unroll 4"
XLA_FLAGS="--xla_gpu_enable_command_buffer=" stage 55 planar_nocb $B --backend planar --batches 1088,16384 \
  --unroll 1 $C --label "gpu planar, command buffers off"
stage 60 kernels $B --count-kernels --backend planar --profile-batch 1088 --cache-dir .jax_cache_gpu --no-mujoco \
  --label "kernels planar"
} 2>&1 | tee "$OUT/log.txt"
(cd "$OUT" && tar czf bench.tgz ./*.json log.txt && rm -f ./*.json log.txt)  # at most 8 files come back
tar czf "$OUT/jax_cache_gpu.tgz" .jax_cache_gpu 2>/dev/null; ls -la "$OUT"
