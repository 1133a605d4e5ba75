#!/usr/bin/env bash
# GPU checks on a bare machine with no network, sized to one call of the device tool: the DEM
# throughput benchmark (issue 2) with --arch cuda at 32,768 and 2.16 million beads, then the
# CUDA counterparts of the CPU physics tests, each stage inside a share of one time budget.
#
# How to run it (device tool; the whole session has 15 minutes of device time, a start costs
# 1-2 of them, one command at most 10):
#
#   run(command="bash benchmarks/gpu.sh", timeout_s=510,
#       carry=[".whl", "benchmarks/.cache/bed_32768_20mm_v1.npz"])
#
# then copy the figures from $OUT (gpu_summary.md) into benchmarks/RESULTS.md. BUDGET_S (default
# 450 s) bounds the script's own wall time, so timeout_s = BUDGET_S + 60 leaves room for the
# start-up; a rerun on the still-warm machine fits in what is left of 15 minutes. What finished
# before a stage ran out of time comes back ($OUT: gpu.log, gpu_summary.md and the benchmark's
# dem_throughput_cuda_<N>.{md,json}: 6 files, under the tool's 8).
#
# That machine has Python 3.12 with numpy, h5py, imageio, matplotlib, pytest, pytest-xdist, rich,
# colorama, pygments (the device library's KINDS.md lists them) but no taichi and no dill.
# Bring those two as wheels (.whl/ is git-ignored; never commit it; 56.4 MB, which with the
# working tree (~4 MB) and the 2.6 MB bed stays under the 64 MiB that travel):
#
#   pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#       --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
#       --platform manylinux2014_x86_64 -d .whl taichi==1.7.4 dill
#
# (taichi 1.7.4 requires numpy, colorama, dill, rich: `unzip -p .whl/taichi-*.whl '*/METADATA' |
# grep ^Requires-Dist`.) The 32,768-bead bed comes from benchmarks/.cache (made by any CPU run of
# dem_throughput.py); without it the benchmark relaxes one first (8,000 steps, on the GPU).
#
# Stages, in order (each gets at most its cap and never more than the budget has left):
#   install 60 s; CUDA smoke 60 s; benchmark 32,768 beads 100 s; benchmark BEADS_BIG 150 s;
#   tests: whatever is left (pytest -n 4 on the one GPU; files in GPU_TESTS below).
# A dry run on a machine without a GPU (checks this script, not the GPU):
#   GPU_ARCH=cpu PYTHON=<a venv's python without taichi> WHL_DIR=<cp3xx wheels> BEADS_BIG=100000 \
#   BIG_RELAX=300 STEPS=200 bash benchmarks/gpu.sh
set -u
cd "$(dirname "$0")/.."
OUT_DIR="${OUT:-/tmp/gpu_out}"
mkdir -p "$OUT_DIR"
ARCH="${GPU_ARCH:-cuda}"
PY="${PYTHON:-python3}"
WHL="${WHL_DIR:-.whl}"
SITE="${SITE_DIR:-/tmp/site}"
BUDGET_S="${BUDGET_S:-450}"
BEADS_BIG="${BEADS_BIG:-2160000}"
BIG_RELAX="${BIG_RELAX:-8000}"
STEPS="${STEPS:-2000}"
GPU_TESTS="${GPU_TESTS:-tests/validation/test_dem_collisions.py tests/validation/test_dem_conservation.py
  tests/unit/test_pair_lists.py tests/unit/test_tangent_plane.py tests/validation/test_exchange.py
  tests/validation/test_coupled_momentum.py tests/validation/test_poisson.py tests/validation/test_flow.py
  tests/validation/test_intruder_contact.py tests/unit/test_ib_kernel.py}"
LOG="$OUT_DIR/gpu.log"
SUMMARY="$OUT_DIR/gpu_summary.md"
T0=$(date +%s)
: > "$LOG"
printf '# benchmarks/gpu.sh (%s, commit %s)\n\n| stage | rc | seconds | limit s |\n|---|---|---|---|\n' \
  "$(date -u +%FT%TZ)" "$(git rev-parse --short HEAD 2>/dev/null || echo '?')" > "$SUMMARY"
RC=0

left() { echo $(( BUDGET_S - ($(date +%s) - T0) )); }

# stage NAME CAP CMD...: CMD under `timeout` of min(CAP, what the budget has left), output to the log
stage() {
  local name=$1 cap=$2 t rc s0
  shift 2
  t=$(left)
  [ "$cap" -lt "$t" ] && t=$cap
  if [ "$t" -lt 10 ]; then
    echo "== $name: skipped, ${t} s of the budget left" | tee -a "$LOG"
    echo "| $name | skipped (budget) | 0 | $cap |" >> "$SUMMARY"
    RC=1
    return 1
  fi
  echo "== $name (at most $t s)" | tee -a "$LOG"
  s0=$(date +%s)
  timeout -k 5 "$t" "$@" >> "$LOG" 2>&1
  rc=$?
  [ $rc -eq 124 ] && echo "== $name: stopped at its $t s" | tee -a "$LOG"
  echo "| $name | $rc | $(( $(date +%s) - s0 )) | $t |" >> "$SUMMARY"
  [ $rc -ne 0 ] && RC=1
  return $rc
}

{ echo "== machine"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || true
  nproc; "$PY" --version; } >> "$LOG" 2>&1

ls "$WHL"/taichi-*.whl > /dev/null 2>&1 || { echo "no taichi wheel in $WHL (see the top of benchmarks/gpu.sh)" | tee -a "$LOG"; exit 2; }
stage install 60 "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
  --target "$SITE" "$WHL"/*.whl || exit 2
export PYTHONPATH="$SITE:$PWD${PYTHONPATH:+:$PYTHONPATH}"
export TI_SKIP_VERSION_CHECK=ON MPLBACKEND=Agg PYTHONUNBUFFERED=1
unset TI_ARCH
stage smoke 60 "$PY" -c "
import numpy, taichi as ti
from dpib_taichi import backend
print('taichi', ti.__version__, 'numpy', numpy.__version__, 'on', backend.init('$ARCH', 'f64'))" || exit 2

# the DEM benchmark: our code only (no LAMMPS there), the fastest of 2 runs, cold compile measured
stage "benchmark 32768" 100 "$PY" benchmarks/dem_throughput.py --arch "$ARCH" --beads 32768 \
  --steps "$STEPS" --repeat 2 --no-lammps --out-dir "$OUT_DIR"
# 2.16 million beads: ~5 GB of fields; the memory pool is sized for it (TI_DEVICE_MEMORY_FRACTION
# is Taichi's ti.init(device_memory_fraction) read from the environment)
TI_DEVICE_MEMORY_FRACTION=0.5 stage "benchmark $BEADS_BIG" 150 "$PY" benchmarks/dem_throughput.py \
  --arch "$ARCH" --beads "$BEADS_BIG" --relax "$BIG_RELAX" --steps "$STEPS" --repeat 2 --no-lammps \
  --out-dir "$OUT_DIR"

# the CPU tests' counterparts on the GPU (tests/conftest.py initialises DPIB_TEST_ARCH)
NW=4
"$PY" -c "import xdist" 2> /dev/null || NW=0
# shellcheck disable=SC2086
DPIB_TEST_ARCH="$ARCH" stage tests 600 "$PY" -m pytest -q -p no:cacheprovider -o addopts="" -m "not slow" \
  -n "$NW" --dist loadfile --durations=15 $GPU_TESTS

{ echo; echo "Budget ${BUDGET_S} s, used $(( $(date +%s) - T0 )) s, rc $RC."; echo
  for f in "$OUT_DIR"/dem_throughput_*.md; do [ -f "$f" ] && { cat "$f"; echo; }; done
  echo '## tests'; echo; grep -E "passed|failed|error" "$LOG" | tail -5 | sed 's/^/    /'
} >> "$SUMMARY"
cat "$SUMMARY"
exit $RC
