#!/usr/bin/env bash
# The fused planner's GPU measurement in one call on one CUDA machine:
#   OUT=DIR T=SECONDS bash benchmarks/fused_gpu.sh
# with atr-jax importable (installed, or PYTHONPATH). Each step gets what is left of T seconds
# (in this order of importance); a failing step does not stop the later ones. Logs, JSON rows,
# the kernel's resources and the paper run's folder (tarred, resumable with --resume) go to
# $OUT; a summary table ends the log.
#   1 build (ptxas -v) and resources: registers, stack frame, spills, occupancy per kernel
#   2 the CUDA equivalence tests (tests/test_native.py: the lane layouts, 1e5 states, replay)
#   3 one paper design: fused layouts (LANESxSPLIT) and XLA on the same keys, warm
#   4 the layout before evaluate_split (a build with -DATR_CUDA_BATCHED=1 -DATR_LDG=0), and
#     the -DATR_NOINLINE=1 build
#   5 energy states/s; 6 the paper preset with the fastest layout, --time-limit
T=${T:-560}
OUT=${OUT:-benchmarks/results/gpu}
LAYOUTS=${LAYOUTS:-"32x2 32x4 32x8 32x16 32x32"}  # fused rows beside 16x1, LANESxSPLIT
STEPS=${STEPS:-10000}  # legal iterations per chain of the planner rows
FP_EXTRA=${FP_EXTRA:-}  # more fused_planner.py arguments (a dry run: "--objects 1 --chains 4")
ENERGY_BATCH=${ENERGY_BATCH:-"65536 1048576"}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/xla}
export ATR_NATIVE_VERBOSE=1  # -Xptxas=-v: the build's log holds each kernel's resources
t0=$(date +%s)
el() { echo $(( $(date +%s) - t0 )); }
left() { echo $(( T - $(el) )); }
tmo() { local l; l=$(left); echo $(( $1 < l ? $1 : (l > 1 ? l : 1) )); }  # min(cap, left)
L=$OUT/log.txt
S=$OUT/steps.txt  # "step rc seconds" per step, for the summary
: > "$S"
step() {  # step NAME CAP CMD...: run CMD under min(CAP, left) s, its output to the log
  local name=$1 cap=$2 s0 rc; shift 2
  s0=$(date +%s)
  echo "== $name (cap $(tmo "$cap") s, at $(el) s)" | tee -a "$L"
  timeout "$(tmo "$cap")" "$@" 2>&1 | tee -a "$L" | tail -"${TAIL:-15}"
  rc=${PIPESTATUS[0]}
  echo "$name $rc $(( $(date +%s) - s0 ))" >> "$S"
  echo "== $name rc $rc, $(( $(date +%s) - s0 )) s" | tee -a "$L"
}
nvidia-smi --query-gpu=name,clocks.max.sm,memory.total --format=csv,noheader | tee -a "$L"

# 1: build, then the kernels' resources (ptxas's report, cudaFuncGetAttributes, occupancy)
TAIL=40 step resources 200 python3 - "$OUT/resources.json" <<'PY'
import json, re, sys
import jax
from atr_jax.planning import native
print(jax.devices())
why = native.why_unavailable()
print("native kernel:", why or "available")
if why is None:
    log = native.build_log("cuda")
    for line in log.splitlines():  # ptxas -v: "Compiling entry function", stack, registers
        if re.search(r"entry function|stack frame|registers|spill", line):
            print("ptxas:", re.sub(r"_ZN\w*?(RunChains|RunAll)\w*", r"\1", line.strip()))
    rows = [native.kernel_info("plan", b) for b in (32, 64, 128)]
    rows.append(native.kernel_info("energy"))
    for r in rows:
        print(json.dumps(r))
    lib = native.library_path("cuda")
    print("library:", lib)
    json.dump(dict(rows=rows, library=str(lib), ptxas=log[-20000:]), open(sys.argv[1], "w"),
              indent=1)
PY
if command -v cuobjdump > /dev/null && [ -f "$OUT/resources.json" ]; then
  lib=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['library'])" \
    "$OUT/resources.json")
  cuobjdump --dump-resource-usage "$lib" 2>&1 | grep -E "Function|REG|STACK" \
    | sed -E 's/_ZN[A-Za-z0-9_]*(RunChains|RunAll)[A-Za-z0-9_]*/\1/' | tee -a "$L"
fi

# 2: the equivalence tests on the card: the lane layouts (lanes x split against one lane, bit
# for bit), 1e5 random and planner states against the JAX kernel, decisions and replay
TAIL=12 step tests 150 env JAX_PLATFORMS=cuda python3 -m pytest -q -rs -p no:cacheprovider \
  -m "slow or not slow" tests/test_native.py \
  -k "lane_layout or lanes_must or random_states or planner_like or makes_the_xla or teacher_forced or stacked_entries"

# 3: one paper design, 8 objects x 100 chains x 10,000 legal iterations: the fused layouts
# (the first fused row is the reference of same_decisions / same_best), then XLA
# shellcheck disable=SC2086
TAIL=16 step planners 240 python3 benchmarks/fused_planner.py --planners fused xla \
  --layouts $LAYOUTS --steps "$STEPS" --warm $FP_EXTRA --out "$OUT/fused_10k.json"

# shellcheck disable=SC2086
# 4: the layout before evaluate_split (one thread per try, its query batch in local memory,
# plain loads): the baseline on this card
TAIL=4 step baseline 100 env ATR_NATIVE_FLAGS="-DATR_CUDA_BATCHED=1 -DATR_LDG=0" \
  python3 benchmarks/fused_planner.py --planners fused --steps "$STEPS" --warm $FP_EXTRA \
  --out "$OUT/fused_10k_baseline.json"

# shellcheck disable=SC2086
# 4b: the build that keeps one copy of the kernel's larger functions (calls instead of inlined
# copies: the planner's code 199 KB instead of 359 KB): whether instruction fetch is what a
# try waits on
TAIL=4 step noinline 100 env ATR_NATIVE_FLAGS="-DATR_NOINLINE=1" \
  python3 benchmarks/fused_planner.py --planners fused --steps "$STEPS" --warm $FP_EXTRA \
  --out "$OUT/fused_10k_noinline.json"

# 5: energy + legality, states/s
# shellcheck disable=SC2086
TAIL=8 step energy 60 python3 -m atr_jax.cli bench energy --batch $ENERGY_BATCH --json

# the fastest layout of step 3 (warm), for the paper run
BEST=$(python3 - "$OUT/fused_10k.json" <<'PY'
import json, sys
try:
    rows = [r for r in json.load(open(sys.argv[1]))["rows"] if r["planner"] == "fused"]
    r = min(rows, key=lambda r: r["warm_seconds"] or r["seconds"])
    print(f"{r['lanes']} {r['split']}")
except Exception:
    print("16 1")
PY
)
echo "fastest layout: $BEST" | tee -a "$L"

# 6: the paper preset with the fused planner on that layout, as far as the time goes
lim=$(( $(left) - 40 ))
if [ "$lim" -gt 30 ]; then
  RES=""; [ -d runs/paper_fused ] && RES="--resume"
  # shellcheck disable=SC2086
  TAIL=6 step paper $(( lim + 30 )) python3 - $BEST $lim $RES <<'PY'
import sys
from atr_jax import cli
from atr_jax.planning import native
native.PLAN_LANES, native.PLAN_SPLIT = int(sys.argv[1]), int(sys.argv[2])
argv = ["run", "--preset", "paper", "--planner", "fused", "--seed", "1", "--quiet",
        "--out", "runs/paper_fused", "--time-limit", sys.argv[3], *sys.argv[4:]]
raise SystemExit(cli.main(argv))
PY
  [ -d runs/paper_fused ] && tar czf "$OUT/paper_fused.tgz" -C runs paper_fused
fi

# the summary
python3 - "$OUT" <<'PY' 2>&1 | tee -a "$L"
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
def load(name):
    try:
        return json.loads((out / name).read_text())
    except Exception:
        return None
print("\n# summary")
for line in (out / "steps.txt").read_text().splitlines():
    name, rc, s = line.split()
    print(f"step {name:10s} rc {rc:>3s} {s:>4s} s")
res = load("resources.json")
for r in (res or {}).get("rows", []):
    print(f"kernel {r['kernel']:6s} block {r['block']:4d}: {r['registers']} registers, "
          f"{r['local_bytes']} B local/thread, {r['blocks_per_sm']} blocks/SM "
          f"(occupancy {r['occupancy']:.2f}, {r['sms']} SMs)")
print("| planner | lanes x split | s (warm) | us / iteration | same decisions | same best |")
print("|---|---:|---:|---:|---:|---:|")
for name in ("fused_10k.json", "fused_10k_baseline.json", "fused_10k_noinline.json"):
    for r in (load(name) or {}).get("rows", []):
        layout = "" if r.get("lanes") is None else f"{r['lanes']}x{r['split']}"
        if "baseline" in name:
            layout += " (batched build)"
        if "noinline" in name:
            layout += " (noinline build)"
        warm = r["warm_seconds"] if r["warm_seconds"] is not None else float("nan")
        print(f"| {r['planner']} | {layout} | {warm:.2f} | {r['us_per_iteration']:.1f} | "
              f"{r['same_decisions']:.3f} | {r['same_best']:.3f} |")
PY
grep -h '"evals_per_s"' "$L" | python3 -c "
import json, sys
for line in sys.stdin:
    try:
        r = json.loads(line)
        print(f\"energy {r.get('kernel', r.get('name'))} batch {r['batch']}: {r['evals_per_s']:.3g} states/s\")
    except Exception:
        pass" | tee -a "$L"
echo "end $(el) s" | tee -a "$L"
