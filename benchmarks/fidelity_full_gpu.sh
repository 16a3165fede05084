#!/usr/bin/env bash
# The variant study's full ATR run (docs/variants/full): the built-in hand planned in GraspIt's
# posture space, stopped at the original design's 72nd energy percentile, seeds 0-4 in one
# batched sweep, on one CUDA machine with atr-jax importable:
#   OUT=DIR T=SECONDS THRESHOLD=X bash benchmarks/fidelity_full_gpu.sh
# The sweep pauses at an iteration boundary before T and resumes where runs/eigen_full holds a
# paused sweep (unpack a returned $OUT/eigen_full.tgz into runs/ first). KILL (default T)
# bounds the sweep's process; a run killed mid-iteration resumes from its last checkpoint. THRESHOLD is the 72nd
# percentile of the original design's planned energies in GraspIt's posture space (atr-jax
# analyse RUN --threshold quantile:0.72 on the variant study's eigen runs gives 11.75-11.99).
T=${T:-560}
OUT=${OUT:-benchmarks/results/fidelity_full}
SEEDS=${SEEDS:-0-4}
THRESHOLD=${THRESHOLD:-11.9}
mkdir -p "$OUT" runs
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/xla}
L=$OUT/log.txt
nvidia-smi --query-gpu=name --format=csv,noheader | tee -a "$L"
resume=()
[ -f runs/eigen_full/sweep.json ] && resume=(--resume)
s=$(date +%s)
timeout "${KILL:-$T}" python3 -m atr_jax.cli sweep --preset paper --set posture=graspit_eigen \
  --set "energy_threshold=$THRESHOLD" --seeds "$SEEDS" --quiet --time-limit $((T - 40)) \
  --out runs/eigen_full "${resume[@]}" > "$OUT/eigen_full.log" 2>&1
echo "eigen_full rc $? wall $(( $(date +%s) - s )) s ${resume[*]}" | tee -a "$L"
tail -5 "$OUT/eigen_full.log"
tar czf "$OUT/eigen_full.tgz" --exclude='*.png' -C runs eigen_full
