#!/usr/bin/env bash
# GPU checks on a bare machine with no network, sized to one call of the device tool: the DEM
# throughput benchmark (issue 2) with --arch cuda at 32,768 and 2.16 million beads, and the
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
# start-up. What finished before a stage ran out of its share comes back ($OUT: gpu.log,
# gpu_tests.log, gpu_summary.md and the benchmark's dem_throughput_cuda_<N>.{md,json}: 7 files, under
# the tool's 8). A full first run leaves ~5 minutes of the 15: not enough for a second full run,
# enough to redo what did not finish on the still-warm machine (its benchmarks/.cache keeps the
# relaxed 2.16 M bed), e.g. SKIP="bench32k tests" BUDGET_S=240 bash benchmarks/gpu.sh.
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
# dem_throughput.py); without it that stage relaxes one first (8,000 steps, on the GPU).
#
# Stages, in order (each gets at most its cap and never more than the budget has left; SKIP names
# stages to leave out): install 60 s; smoke 60 s (Taichi on the GPU); bench32k 90 s (2 timed
# runs of STEPS steps); tests 150 s (GPU_TESTS, pytest -n 4 on the one GPU, -v so that a run
# stopped early still lists what passed); bigbed 120 s (the BEADS_BIG lattice bed relaxed
# BIG_RELAX steps on the GPU, saved whole or not at all); bigbench, what is left (one timed run of
# BIG_STEPS steps from that bed).
# A dry run on a machine without a GPU (checks this script, not the GPU):
#   GPU_ARCH=cpu PYTHON=<a venv's python without taichi> WHL_DIR=<cp3xx wheels> BEADS_BIG=100000 \
#   BIG_RELAX=300 STEPS=200 BIG_STEPS=100 bash benchmarks/gpu.sh
set -u
cd "$(dirname "$0")/.."
OUT_DIR="${OUT:-/tmp/gpu_out}"
mkdir -p "$OUT_DIR"
ARCH="${GPU_ARCH:-cuda}"
PY="${PYTHON:-python3}"
WHL="${WHL_DIR:-.whl}"
SITE="${SITE_DIR:-/tmp/site}"
BUDGET_S="${BUDGET_S:-450}"
SKIP="${SKIP:-}"
BEADS_BIG="${BEADS_BIG:-2160000}"
BIG_RELAX="${BIG_RELAX:-4000}"
STEPS="${STEPS:-2000}"
BIG_STEPS="${BIG_STEPS:-500}"
GPU_TESTS="${GPU_TESTS:-tests/validation/test_dem_collisions.py tests/validation/test_dem_conservation.py
  tests/unit/test_pair_lists.py tests/unit/test_tangent_plane.py tests/validation/test_exchange.py
  tests/validation/test_coupled_momentum.py tests/validation/test_poisson.py tests/validation/test_flow.py
  tests/validation/test_intruder_contact.py tests/unit/test_ib_kernel.py}"
LOG="$OUT_DIR/gpu.log"
TLOG="$OUT_DIR/gpu_tests.log"
SUMMARY="$OUT_DIR/gpu_summary.md"
T0=$(date +%s)
: > "$LOG"
printf '# benchmarks/gpu.sh (%s, commit %s, budget %s s)\n\n| stage | rc | seconds | limit s |\n|---|---|---|---|\n' \
  "$(date -u +%FT%TZ)" "$(git rev-parse --short HEAD 2>/dev/null || echo '?')" "$BUDGET_S" > "$SUMMARY"
RC=0

left() { echo $(( BUDGET_S - ($(date +%s) - T0) )); }

# the summary's closing lines, however the script ends
finish() {
  { echo; echo "Used $(( $(date +%s) - T0 )) s of ${BUDGET_S}, rc $RC."; echo
    for f in "$OUT_DIR"/dem_throughput_*.md; do [ -f "$f" ] && { cat "$f"; echo; }; done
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

# stage NAME CAP CMD...: CMD under `timeout` of min(CAP, what the budget has left), output to the log
stage() {
  local name=$1 cap=$2 t rc s0
  shift 2
  case " $SKIP " in *" $name "*) echo "| $name | skipped (SKIP) | 0 | - |" >> "$SUMMARY"; return 0;; esac
  t=$(left)
  [ "$cap" -lt "$t" ] && t=$cap
  if [ "$t" -lt 10 ]; then
    echo "== $name: skipped, ${t} s of the budget left" | tee -a "$LOG"
    echo "| $name | skipped (budget) | 0 | $t |" >> "$SUMMARY"
    RC=1
    return 1
  fi
  echo "== $name (at most $t s)" | tee -a "$LOG"
  s0=$(date +%s)
  timeout -k 5 "$t" "$@" >> "$LOG" 2>&1
  rc=$?
  case $rc in 124|137) echo "== $name: stopped at its $t s" | tee -a "$LOG";; esac
  echo "| $name | $rc | $(( $(date +%s) - s0 )) | $t |" >> "$SUMMARY"
  [ $rc -ne 0 ] && RC=1
  return $rc
}

{ echo "== machine"; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || true
  nproc; "$PY" --version; } >> "$LOG" 2>&1

ls "$WHL"/taichi-*.whl > /dev/null 2>&1 || { echo "no taichi wheel in $WHL (see the top of benchmarks/gpu.sh)" | tee -a "$LOG"; RC=2; exit 2; }
stage install 60 "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
  --target "$SITE" "$WHL"/*.whl || { RC=2; exit 2; }
export PYTHONPATH="$SITE:$PWD${PYTHONPATH:+:$PYTHONPATH}"
export TI_SKIP_VERSION_CHECK=ON MPLBACKEND=Agg PYTHONUNBUFFERED=1
unset TI_ARCH
stage smoke 60 "$PY" -c "
import numpy, taichi as ti
from dpib_taichi import backend
print('taichi', ti.__version__, 'numpy', numpy.__version__, 'on', backend.init('$ARCH', 'f64'))" || { RC=2; exit 2; }

# the DEM benchmark: our code only (no LAMMPS there), the fastest of 2 runs, cold compile measured
stage bench32k 90 "$PY" benchmarks/dem_throughput.py --arch "$ARCH" --beads 32768 \
  --steps "$STEPS" --repeat 2 --split-steps 20 --no-lammps --out-dir "$OUT_DIR"

# the CPU tests' counterparts on the GPU (tests/conftest.py initialises DPIB_TEST_ARCH)
XDIST=()
"$PY" -c "import xdist" 2> /dev/null && XDIST=(-n 4 --dist loadfile)
# shellcheck disable=SC2086
DPIB_TEST_ARCH="$ARCH" stage tests 150 bash -c '"$@" > "'"$TLOG"'" 2>&1' _ \
  "$PY" -m pytest -v -rfE -p no:cacheprovider -o addopts="" -m "not slow" ${XDIST[@]+"${XDIST[@]}"} $GPU_TESTS

# 2.16 million beads (~5 GB of fields; the memory pool sized for them: TI_DEVICE_MEMORY_FRACTION is
# Taichi's ti.init(device_memory_fraction) read from the environment). The bed first, in a stage of
# its own, so that a rerun on the warm machine finds it in benchmarks/.cache
export TI_DEVICE_MEMORY_FRACTION=0.5
stage bigbed 120 "$PY" benchmarks/dem_throughput.py --prepare-only --arch "$ARCH" --beads "$BEADS_BIG" \
  --relax "$BIG_RELAX"
stage bigbench 300 "$PY" benchmarks/dem_throughput.py --arch "$ARCH" --beads "$BEADS_BIG" --relax "$BIG_RELAX" \
  --steps "$BIG_STEPS" --repeat 1 --split-steps 10 --no-lammps --out-dir "$OUT_DIR"
exit $RC
