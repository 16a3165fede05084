#!/usr/bin/env bash
# The batched sweep's GPU measurement on one CUDA machine: the paper preset's single seed-1 run and the
# 5-seed batched sweep, same card, same planner, each resumable across calls:
#   OUT=DIR T=SECONDS PLANNER=fused PRESET=paper bash benchmarks/sweep_gpu.sh
# with atr-jax importable. Run folders: runs/gpu_single (seed 1) and runs/gpu_sweep (seeds 0-4);
# carry runs/ (or untar $OUT/*.tgz into runs/) to continue in the next call. The single run goes
# first (it is the baseline); the sweep gets what is left. Each process's wall time is logged;
# the per-iteration times are in each report.json.
T=${T:-560}
OUT=${OUT:-benchmarks/results/gpu_sweep}
PLANNER=${PLANNER:-fused}
PRESET=${PRESET:-paper}
mkdir -p "$OUT" runs
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/xla}
t0=$(date +%s)
el() { echo $(( $(date +%s) - t0 )); }
left() { echo $(( T - $(el) )); }
L=$OUT/log.txt
nvidia-smi --query-gpu=name --format=csv,noheader | tee -a "$L"
step() {  # step NAME FOLDER ARGS...: one resumable process under what is left of T
  local name=$1 dir=$2; shift 2
  local lim=$(( $(left) - 40 ))
  [ "$lim" -gt 30 ] || return 0
  local res=""; [ -d "$dir" ] && res="--resume"
  local s=$(date +%s)
  timeout $(( lim + 30 )) python3 -m atr_jax.cli "$@" --planner "$PLANNER" --quiet \
    --out "$dir" $res --time-limit "$lim" > "$OUT/$name.log" 2>&1
  local rc=$?
  echo "$name rc $rc wall $(( $(date +%s) - s )) s (limit $lim)" | tee -a "$L"
  [ "$rc" -eq 0 ] && touch "$dir.done"  # finished (3: paused at the time limit)
  tail -4 "$OUT/$name.log"
  tar czf "$OUT/$name.tgz" -C runs "$(basename "$dir")"
}
[ -f runs/gpu_single.done ] || step single runs/gpu_single run --preset "$PRESET" --seed 1
[ -f runs/gpu_sweep.done ] || step sweep runs/gpu_sweep sweep --preset "$PRESET" --seeds 0-4
echo "end $(el) s" | tee -a "$L"
