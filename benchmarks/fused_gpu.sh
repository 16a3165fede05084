#!/usr/bin/env bash
# The fused planner's GPU measurement in one call on one CUDA machine:
#   OUT=DIR T=SECONDS bash benchmarks/fused_gpu.sh
# with atr-jax importable (installed, or PYTHONPATH). Each step gets what is left of T seconds;
# logs, JSON rows and the paper run's folder (tarred, resumable with --resume) go to $OUT.
# With a small T the later steps get what is left (in this order of importance).
T=${T:-590}
OUT=${OUT:-benchmarks/results/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/xla}
t0=$(date +%s)
el() { echo $(( $(date +%s) - t0 )); }
left() { echo $(( T - $(el) )); }
tmo() { local l; l=$(left); echo $(( $1 < l ? $1 : (l > 1 ? l : 1) )); }  # min(cap, left)
L=$OUT/log.txt
nvidia-smi --query-gpu=name,clocks.max.sm,memory.total --format=csv,noheader | tee -a "$L"
timeout "$(tmo 150)" python3 -c "
from atr_jax import native; import jax; print(jax.devices())
print('native kernel:', native.why_unavailable() or 'available')" 2>&1 | tee -a "$L"
echo "build $(el) s" | tee -a "$L"
# one paper design, both planners on the same keys; the extra row: one thread per chain
timeout "$(tmo 170)" python3 benchmarks/fused_planner.py --planners fused xla --fused-tries 1 \
  --cuda-blocks 32 128 --steps 10000 --warm --out "$OUT/fused_10k.json" 2>&1 | tee -a "$L" | tail -12
echo "planners $(el) s" | tee -a "$L"
# builds holding fewer queries at once per thread (csrc/state.h ATR_QUERY_BATCH; default 32):
# the fastest (warm) of the three runs the rest of this script
for qb in 1 4; do
  ATR_NATIVE_FLAGS=-DATR_QUERY_BATCH=$qb timeout "$(tmo 90)" python3 benchmarks/fused_planner.py \
    --planners fused --steps 10000 --warm --out "$OUT/fused_10k_qb$qb.json" 2>&1 | tee -a "$L" | tail -3
done
QB=$(python3 - "$OUT" <<'PY'
import json, pathlib, sys
best = (None, 32)
for qb, name in ((32, "fused_10k.json"), (1, "fused_10k_qb1.json"), (4, "fused_10k_qb4.json")):
    f = pathlib.Path(sys.argv[1], name)
    if f.exists():
        rows = [r for r in json.loads(f.read_text())["rows"] if r["planner"] == "fused"]
        t = rows[0]["warm_seconds"] if rows else None
        if t is not None and (best[0] is None or t < 0.95 * best[0]):
            best = (t, qb)
print(best[1])
PY
)
[ "$QB" != 32 ] && export ATR_NATIVE_FLAGS=-DATR_QUERY_BATCH=$QB
echo "query batch $QB, variants $(el) s" | tee -a "$L"
timeout "$(tmo 60)" python3 -m atr_jax.cli bench energy --batch 65536 1048576 2>&1 | tee -a "$L" | tail -8
echo "energy $(el) s" | tee -a "$L"
# the equivalence tests against the CUDA kernel (the slow 20,000-iteration quantiles too)
set -o pipefail
JAX_PLATFORMS=cuda timeout "$(tmo 150)" python3 -m pytest -q -rs -m "slow or not slow" \
  tests/test_native.py 2>&1 | tee -a "$L" | tail -12
trc=$?
set +o pipefail
echo "tests rc $trc $(el) s" | tee -a "$L"
# a failure on the GPU alone: the kernel's memory accesses and warp collectives checked on the
# small equivalence tests (compute-sanitizer's memcheck, then synccheck for the lane layout)
if [ "$trc" -ne 0 ] && command -v compute-sanitizer > /dev/null; then
  for tool in memcheck synccheck; do
    JAX_PLATFORMS=cuda timeout "$(tmo 90)" compute-sanitizer --tool $tool --print-limit 20 \
      python3 -m pytest -q -x tests/test_native.py -k "random_states or lane_layout" 2>&1 \
      | tee "$OUT/sanitizer_$tool.txt" | tail -25
  done
  echo "sanitizer $(el) s" | tee -a "$L"
fi
lim=$(( $(left) - 40 ))
if [ "$lim" -gt 30 ]; then
  RES=""; [ -d runs/paper_fused ] && RES="--resume"
  timeout $(( lim + 30 )) python3 -m atr_jax.cli run --preset paper --planner fused --seed 1 \
    --quiet --out runs/paper_fused $RES --time-limit "$lim" > "$OUT/paper_fused.log" 2>&1
  echo "run rc $?" | tee -a "$L"
  tail -6 "$OUT/paper_fused.log"
  tar czf "$OUT/paper_fused.tgz" -C runs paper_fused
fi
echo "end $(el) s" | tee -a "$L"
