#!/usr/bin/env bash
# GPU checks on any CUDA machine, from a clean checkout: the DEM throughput benchmark with
# --arch cuda at 32,768 and 2.16 million beads (f64, and at 32,768 also time.precision "mixed"),
# the kernel profile and compile times of a coupled impact step in f64, mixed and f32, and the
# CUDA counterparts of the CPU physics tests.
#
#   bash benchmarks/gpu.sh [OUT_DIR]
#
# OUT_DIR (default benchmarks/results/gpu): where the logs, the benchmark's results page
# (dem_throughput.md and its .json) and the summary (gpu_summary.md) go. Run from anywhere; the
# script works in the checkout it belongs to. Settings, all from the environment:
#
#   PYTHON     the Python to use (default python3); it needs the package's dependencies
#              (pyproject.toml) and pytest, or WHEELS to install them from
#   WHEELS     optional: a folder of wheels (e.g. taichi, dill) installed offline into SITE first,
#              for a machine with no network; made elsewhere with
#                pip download --only-binary=:all: --python-version 3.X -d WHEELS taichi==1.7.4 dill
#   SITE       where WHEELS are installed (default OUT_DIR/site; put first on PYTHONPATH)
#   GPU_ARCH   the Taichi arch (default cuda; "cpu" checks this script on a machine without a GPU)
#   BUDGET_S   a wall-time budget for the whole script, in seconds (default 0: none). With a budget
#              each stage also stops at its cap (below) and never runs past what is left, and what
#              finished is still summarised
#   SKIP       stages to leave out, e.g. SKIP="tests bigbed bigbench"
#   BEADS      beads of the first benchmark (default 32768), RELAX its bed's relaxation steps when
#              benchmarks/.cache has no bed yet (default 8000), STEPS its timed steps (default 2000)
#   BEADS_BIG  beads of the big bed (default 2160000), BIG_RELAX its relaxation steps (default
#              4000), BIG_STEPS its timed steps (default 500)
#   PROFILE_BEADS, PROFILE_STEPS  the coupled step profiled (default 47000 beads, 200 steps)
#   SEG_COUNT, SEG_STEPS  the paper's scene on a tiled bed (default 2160000 beads, 300 DEM steps)
#   GPU_TESTS  the test files run with DPIB_TEST_ARCH=GPU_ARCH (default: the list below)
#
# Stages, in order (cap in seconds, applied only with BUDGET_S): install 120 (only with WHEELS),
# smoke 60 (Taichi on the GPU), bench 120 (BEADS, 2 timed runs), benchmixed 120 (the same under
# mixed precision), profile 240, profilemixed 240 and profile32 240 (benchmarks/kernel_profile.py
# in f64, mixed and f32: cold and warm compile, Taichi's kernel profiler table), tests 300 (GPU_TESTS: pytest,
# -n 4 when pytest-xdist is there, -v so that a run stopped early still lists what passed),
# bigbed 300 (the BEADS_BIG lattice bed relaxed on the GPU, saved to benchmarks/.cache whole or
# not at all, so that a rerun finds it), bigbench 600 (one timed run from that bed), segment 600
# (benchmarks/paper_segment.py: scenes/paper/impact.toml on a tiled bed of SEG_COUNT beads with gas,
# intruder and output, run once without and once with Taichi's kernel profiler for its phases;
# --skip-small: the 47k references are CPU work and would not fit the stage's 600 s).
# Exit status: 0 when every stage that ran passed, 1 otherwise, 2 when Taichi cannot start.
#
# A dry run on a machine without a GPU (checks this script, not the GPU):
#   GPU_ARCH=cpu BEADS=4096 RELAX=500 STEPS=100 BEADS_BIG=20000 BIG_RELAX=200 BIG_STEPS=50 \
#     PROFILE_BEADS=3000 PROFILE_STEPS=20 SEG_COUNT=50000 SEG_STEPS=30 GPU_TESTS=tests/unit/test_ib_kernel.py \
#     bash benchmarks/gpu.sh /tmp/gpu_dry
set -u
cd "$(dirname "$0")/.."
OUT_DIR="${1:-${GPU_OUT:-benchmarks/results/gpu}}"
mkdir -p "$OUT_DIR"
OUT_DIR="$(cd "$OUT_DIR" && pwd)"
ARCH="${GPU_ARCH:-cuda}"
PY="${PYTHON:-python3}"
WHEELS="${WHEELS:-}"
SITE="${SITE:-$OUT_DIR/site}"
BUDGET_S="${BUDGET_S:-0}"
SKIP="${SKIP:-}"
BEADS="${BEADS:-32768}"
RELAX="${RELAX:-8000}"
STEPS="${STEPS:-2000}"
BEADS_BIG="${BEADS_BIG:-2160000}"
BIG_RELAX="${BIG_RELAX:-4000}"
BIG_STEPS="${BIG_STEPS:-500}"
PROFILE_BEADS="${PROFILE_BEADS:-47000}"
PROFILE_STEPS="${PROFILE_STEPS:-200}"
SEG_COUNT="${SEG_COUNT:-2160000}"
SEG_STEPS="${SEG_STEPS:-300}"
GPU_TESTS="${GPU_TESTS:-tests/validation/test_dem_collisions.py tests/validation/test_dem_conservation.py
  tests/unit/test_pair_lists.py tests/unit/test_tangent_plane.py tests/validation/test_exchange.py
  tests/validation/test_coupled_momentum.py tests/validation/test_poisson.py tests/validation/test_flow.py
  tests/validation/test_intruder_contact.py tests/unit/test_ib_kernel.py tests/stability/test_escape.py}"
LOG="$OUT_DIR/gpu.log"
TLOG="$OUT_DIR/gpu_tests.log"
SUMMARY="$OUT_DIR/gpu_summary.md"
T0=$(date +%s)
: > "$LOG"
printf '# benchmarks/gpu.sh (%s, arch %s, budget %s s)\n\n| stage | rc | seconds | limit s |\n|---|---|---|---|\n' \
  "$(date -u +%F)" "$ARCH" "$BUDGET_S" > "$SUMMARY"
RC=0

left() { echo $(( BUDGET_S - ($(date +%s) - T0) )); }

# the summary's closing lines, however the script ends
finish() {
  { echo; echo "Used $(( $(date +%s) - T0 )) s, rc $RC."; echo
    [ -f "$OUT_DIR/dem_throughput.md" ] && { cat "$OUT_DIR/dem_throughput.md"; echo; }
    [ -f "$OUT_DIR/kernel_profile.md" ] && { cat "$OUT_DIR/kernel_profile.md"; echo; }
    [ -f "$OUT_DIR/paper_segment.md" ] && { cat "$OUT_DIR/paper_segment.md"; echo; }
    echo '## tests'; echo
    if [ -s "$TLOG" ]; then
      echo "$(grep -c ' PASSED' "$TLOG") passed, $(grep -c ' FAILED' "$TLOG") failed, $(grep -c ' ERROR' "$TLOG") errors (gpu_tests.log)"
      grep -E '^(FAILED|ERROR) ' "$TLOG" | sed 's/^/    /'
      grep -E '^=+ .*(passed|failed|error)' "$TLOG" | tail -1 | sed 's/^/    /'
    else
      echo "not run"
    fi
  } >> "$SUMMARY"
  cat "$SUMMARY"
}
trap finish EXIT

# stage NAME CAP CMD...: CMD with its output in the log; with a budget, under `timeout` of
# min(CAP, what the budget has left)
stage() {
  local name=$1 cap=$2 t rc s0
  shift 2
  case " $SKIP " in *" $name "*) echo "| $name | skipped (SKIP) | 0 | - |" >> "$SUMMARY"; return 0;; esac
  s0=$(date +%s)
  if [ "$BUDGET_S" -gt 0 ]; then
    t=$(left)
    [ "$cap" -lt "$t" ] && t=$cap
    if [ "$t" -lt 10 ]; then
      echo "== $name: skipped, ${t} s of the budget left" | tee -a "$LOG"
      echo "| $name | skipped (budget) | 0 | $t |" >> "$SUMMARY"
      RC=1
      return 1
    fi
    echo "== $name (at most $t s)" | tee -a "$LOG"
    timeout -k 5 "$t" "$@" >> "$LOG" 2>&1
    rc=$?
    case $rc in 124|137) echo "== $name: stopped at its $t s" | tee -a "$LOG";; esac
  else
    t=-
    echo "== $name" | tee -a "$LOG"
    "$@" >> "$LOG" 2>&1
    rc=$?
  fi
  echo "| $name | $rc | $(( $(date +%s) - s0 )) | $t |" >> "$SUMMARY"
  [ $rc -ne 0 ] && RC=1
  return $rc
}

{ echo "== machine"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || true
  nproc; "$PY" --version; } >> "$LOG" 2>&1

if [ -n "$WHEELS" ]; then
  ls "$WHEELS"/*.whl > /dev/null 2>&1 || { echo "WHEELS=$WHEELS holds no wheel" | tee -a "$LOG"; RC=2; exit 2; }
  stage install 120 "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$SITE" "$WHEELS"/*.whl || { RC=2; exit 2; }
  export PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}"
fi
export TI_SKIP_VERSION_CHECK=ON MPLBACKEND=Agg PYTHONUNBUFFERED=1
unset TI_ARCH
stage smoke 60 "$PY" -c "
import numpy, taichi as ti
from dpib_taichi import backend
print('taichi', ti.__version__, 'numpy', numpy.__version__, 'on', backend.init('$ARCH', 'f64'))" || { RC=2; exit 2; }

# the DEM benchmark: our code only (LAMMPS is a CPU code), the fastest of 2 runs, cold compile measured
stage bench 120 "$PY" -m benchmarks.dem_throughput --arch "$ARCH" --beads "$BEADS" --relax "$RELAX" \
  --steps "$STEPS" --repeat 2 --split-steps 20 --no-lammps --out "$OUT_DIR"
stage benchmixed 120 "$PY" -m benchmarks.dem_throughput --arch "$ARCH" --beads "$BEADS" --relax "$RELAX" \
  --steps "$STEPS" --repeat 2 --split-steps 20 --no-lammps --precision mixed --out "$OUT_DIR"

# compile times and the kernels of a coupled impact step, f64, mixed and f32
stage profile 240 "$PY" -m benchmarks.kernel_profile --arch "$ARCH" --beads "$PROFILE_BEADS" \
  --steps "$PROFILE_STEPS" --out "$OUT_DIR"
stage profilemixed 240 "$PY" -m benchmarks.kernel_profile --arch "$ARCH" --beads "$PROFILE_BEADS" \
  --steps "$PROFILE_STEPS" --precision mixed --out "$OUT_DIR"
stage profile32 240 "$PY" -m benchmarks.kernel_profile --arch "$ARCH" --beads "$PROFILE_BEADS" \
  --steps "$PROFILE_STEPS" --precision f32 --out "$OUT_DIR"

# the CPU tests' counterparts on the GPU (tests/conftest.py initialises DPIB_TEST_ARCH)
XDIST=()
"$PY" -c "import xdist" 2> /dev/null && XDIST=(-n 4 --dist loadfile)
# shellcheck disable=SC2086
DPIB_TEST_ARCH="$ARCH" stage tests 300 bash -c '"$@" > "'"$TLOG"'" 2>&1' _ \
  "$PY" -m pytest -v -rfE -p no:cacheprovider -o addopts="" -m "not slow" ${XDIST[@]+"${XDIST[@]}"} $GPU_TESTS

# 2.16 million beads (~5 GB of fields; TI_DEVICE_MEMORY_FRACTION is Taichi's
# ti.init(device_memory_fraction) read from the environment). The bed first, in a stage of its
# own, so that a rerun finds it in benchmarks/.cache
export TI_DEVICE_MEMORY_FRACTION="${TI_DEVICE_MEMORY_FRACTION:-0.5}"
stage bigbed 300 "$PY" -m benchmarks.dem_throughput --prepare-only --arch "$ARCH" --beads "$BEADS_BIG" \
  --relax "$BIG_RELAX"
stage bigbench 600 "$PY" -m benchmarks.dem_throughput --arch "$ARCH" --beads "$BEADS_BIG" --relax "$BIG_RELAX" \
  --steps "$BIG_STEPS" --repeat 1 --split-steps 10 --no-lammps --out "$OUT_DIR"

# the paper's scene end to end (gas, intruder, output) on a tiled bed: its first run prepares
# scenes/study/gas_size/bed_05mm.toml (94,593 beads) into the bed cache to tile from
stage segment 600 "$PY" -m benchmarks.paper_segment --arch "$ARCH" --count "$SEG_COUNT" --steps "$SEG_STEPS" \
  --skip-small --out "$OUT_DIR/segment_work" --results "$OUT_DIR"
exit $RC
