#!/usr/bin/env bash
# One device command: the fused kernel (numba-cuda) against the JAX planar step on the same card, then one
# w_sweep generation pair on each implementation (pop 64 x 26 speeds x 3 courses, 10 s), all in $OUT/fused_gpu.tgz.
# Usage (on the device, repo root, carrying .whl): bash benchmarks/gpu_fused.sh [sweep generations (default 2; 0 = none)]
source experiments/device_setup.sh || exit 1
G=${1:-2}
W=results/paper/runner_3ms/best_w.json; B=benchmarks/bench_step.py
C="--steps 500 --repeats 3 --no-mujoco --cache-dir .jax_cache_gpu --w $W"
{
nvidia-smi --query-gpu=name,clocks.max.sm --format=csv,noheader; lscpu | grep -m1 "Model name"
python3 -c "import numba, numba.cuda as c; print('numba', numba.__version__, c.is_available())"
stage 240 fused_gpu $B --backend fused --fused-target gpu --batches 64,4096,4992,65536 $C --label "gpu fused numba-cuda, 64 threads/block"
stage 60 fused_gpu_t32 $B --backend fused --fused-target gpu --batches 4992 --fused-threads 32 $C --label "gpu fused, 32 threads/block"
stage 150 planar_gpu $B --backend planar --batches 64,4096,4992,65536 $C --label "gpu planar jax (float32 dots)"
sweep() { local b=$1; echo "== w_sweep $b"; timeout ${2:-150} python3 -m experiments.cli run w_sweep --backend "$b" --generations "$G" \
  --out "/tmp/ws_$b" --overwrite 2>&1 | grep -v "Failed to import" | grep -v "^  " | tail -n 8
  cp "/tmp/ws_$b/history.csv" "$OUT/ws_history_$b.csv" 2>/dev/null; cp "/tmp/ws_$b/provenance.json" "$OUT/ws_prov_$b.json" 2>/dev/null; }
if [ "$G" != 0 ]; then sweep fused 120; sweep planar 150; fi
} 2>&1 | tee "$OUT/log.txt"
(cd "$OUT" && tar czf fused_gpu.tgz ./*.json ./*.csv log.txt 2>/dev/null && rm -f ./*.json ./*.csv)
ls -la "$OUT"
