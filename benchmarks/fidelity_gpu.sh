#!/usr/bin/env bash
# The variant study's runs (docs/variants): the Original design at the paper's budget, seeds
# 0-2, one batched sweep per variant, on one CUDA machine with atr-jax importable:
#   OUT=DIR T=SECONDS bash benchmarks/fidelity_gpu.sh normal radial tangential eigen
# normal|radial|tangential: the paper hand as MJCF with that base-rotation axis
# (examples/base_rotation/make.py); eigen: the built-in hand planned in GraspIt's posture space
# (posture = "graspit_eigen"). Each variant's run folders come back as $OUT/<variant>.tgz (no
# pictures); a variant whose sweep would not finish in what is left of T is skipped.
T=${T:-560}
OUT=${OUT:-benchmarks/results/fidelity}
SEEDS=${SEEDS:-0-2}
mkdir -p "$OUT" runs
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/xla}
t0=$(date +%s)
left() { echo $(( T - ($(date +%s) - t0) )); }
L=$OUT/log.txt
nvidia-smi --query-gpu=name --format=csv,noheader | tee -a "$L"
python3 examples/base_rotation/make.py > /dev/null
for v in "$@"; do
  lim=$(( $(left) - 30 ))
  [ "$lim" -gt 120 ] || { echo "$v skipped ($lim s left)" | tee -a "$L"; continue; }
  case $v in
    eigen) args=(--preset paper --set posture=graspit_eigen --set max_iterations=0) ;;
    *) args=(--config "examples/base_rotation/base_$v.toml") ;;
  esac
  s=$(date +%s)
  timeout "$lim" python3 -m atr_jax.cli sweep "${args[@]}" --seeds "$SEEDS" --quiet \
    --out "runs/$v" > "$OUT/$v.log" 2>&1
  echo "$v rc $? wall $(( $(date +%s) - s )) s" | tee -a "$L"
  tail -3 "$OUT/$v.log"
  tar czf "$OUT/$v.tgz" --exclude='*.png' -C runs "$v"
done
echo "end $(( $(date +%s) - t0 )) s" | tee -a "$L"
