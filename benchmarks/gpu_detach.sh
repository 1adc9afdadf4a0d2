#!/usr/bin/env bash
# A device visit longer than one command (at most 10 minutes each, the machine kept warm between them):
#   bash benchmarks/gpu_detach.sh start 'CPU ITEMS' 'GPU ITEMS' SECONDS   (first command)
#   bash benchmarks/gpu_detach.sh collect SECONDS                         (each later one)
# `start` copies the working tree (without .git) to $VISIT (/tmp/visit) and runs benchmarks/gpu_paper.sh there
# in its own process session (setsid): it runs on between commands until the machine goes back, and the next
# command's fresh copy of the working tree does not touch its folders. `collect` waits up to SECONDS (less if
# the visit ends first), then moves the items that finished ($VISIT/out/*.tgz) into $OUT and packs a snapshot of
# the folders still being written ($PB, results/beyond/*_gpu, logs) as $OUT/snapshot.tgz: whatever the next
# command finds, the last good checkpoints have come back. The same environment as gpu_paper.sh (PB,
# NEUROMECH_COMMIT, CPU_CORES, GPU_CORES, CPU_THREADS), given to `start`; `collect` reads PB from what `start`
# wrote ($VISIT/env), not from its own environment, so that a later command cannot pack another folder than the
# one the searches write.
VISIT=${VISIT:-/tmp/visit}
collect() {
  PB=$(cat "$VISIT/env" 2>/dev/null) || { echo "gpu_detach: no visit started in $VISIT" >&2; return 1; }
  local t=0 limit=$1
  while [ $t -lt "$limit" ] && [ ! -f "$VISIT/done" ]; do sleep 5; t=$(( t + 5 )); done
  echo "== collect after ${t} s: $([ -f "$VISIT/done" ] && echo "visit finished" || echo "visit running")"
  mv "$VISIT"/out/*.tgz "$OUT"/ 2>/dev/null
  (cd "$VISIT/repo" && tar czf "$OUT/snapshot.tgz" "$PB" results/beyond/*_gpu logs) \
    || echo "gpu_detach: the snapshot missed a folder (above)" >&2
  tail -n 30 "$VISIT/visit.log"; ls -la "$OUT"
}
case $1 in
  start)
    mkdir -p "$VISIT/out" "$VISIT/repo"; rm -f "$VISIT/done"; echo "${PB:-results/paper_budget}" > "$VISIT/env"
    tar cf - --exclude=./.git . | tar xf - -C "$VISIT/repo"
    (cd "$VISIT/repo" && OUT=$VISIT/out setsid bash -c \
      "bash benchmarks/gpu_paper.sh \"\$0\" \"\$1\" > $VISIT/visit.log 2>&1; touch $VISIT/done" "$2" "$3" &)
    collect "${4:-480}" ;;
  collect) collect "${2:-540}" ;;
  *) echo "usage: gpu_detach.sh start 'CPU ITEMS' 'GPU ITEMS' SECONDS | collect SECONDS" >&2; exit 2 ;;
esac
