#!/usr/bin/env bash
# One device command that gathers every GPU figure of issue 5 (run through the `device` tool; see
# benchmarks/RESULTS.md). Each stage has its own timeout so one slow compile cannot eat the others, and
# the stage budgets (with ~60 s of setup) stay under the 600 s command limit. The w_sweep state is
# packed as soon as the search stops, so it comes back even if a later stage is cut.
# Usage (on the device, repo root): bash benchmarks/gpu_session.sh [w_sweep_minutes (default 2)]
# RESUME=1 continues a carried results/w_sweep (checkpoints) instead of starting it.
source experiments/device_setup.sh || exit 1
W_MIN=${1:-2}
timeout 190 python3 benchmarks/bench_step.py --backend planar --batches 64,1088,4096,16384 --steps 500 \
  --repeats 2 --no-mujoco --cache-dir .jax_cache_gpu --label "gpu planar" --out $OUT/bench_planar.json \
  > $OUT/bench_planar.log 2>&1; echo "planar rc=$?"; tail -n 20 $OUT/bench_planar.log
timeout 45 python3 benchmarks/bench_step.py --mujoco-only --steps 500 --repeats 3 --label "device host CPU" \
  --out $OUT/bench_cmujoco.json > $OUT/bench_cmujoco.log 2>&1; echo "cmujoco rc=$?"; tail -n 12 $OUT/bench_cmujoco.log
timeout 90 python3 benchmarks/bench_step.py --backend mjx --batches 1088 --steps 500 --repeats 2 \
  --no-mujoco --cache-dir .jax_cache_gpu --label "gpu mjx" --out $OUT/bench_mjx.json \
  > $OUT/bench_mjx.log 2>&1; echo "mjx rc=$?"; tail -n 10 $OUT/bench_mjx.log
if [ "$W_MIN" != 0 ]; then
  # --max-minutes stops it checkpointed; the outer timeout is a backstop (compile + one generation)
  timeout $(( W_MIN * 60 + 90 )) python3 -m experiments.cli run w_sweep ${RESUME:+--resume} \
    --max-minutes $W_MIN > $OUT/w_sweep.log 2>&1
  echo "w_sweep rc=$?"; tail -n 15 $OUT/w_sweep.log
  tar czf $OUT/w_sweep.tgz results/w_sweep 2>/dev/null
fi
tar czf $OUT/jax_cache_gpu.tgz .jax_cache_gpu 2>/dev/null; ls -la $OUT
