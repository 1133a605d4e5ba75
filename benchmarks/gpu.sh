#!/usr/bin/env bash
# GPU checks on a bare machine with no network: the CUDA counterparts of the CPU tests and the
# DEM throughput benchmark (issue 2) at 32,768 and 2.16 million beads.
#
# The machine has Python 3.12 with numpy, h5py, imageio and matplotlib, but no taichi, no dill
# and no pytest. Prepare the wheels on a machine with network, from the repo root (.whl/ is
# git-ignored; never commit it; about 57 MB, taichi alone 56 MB):
#
#   pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#       --platform manylinux_2_27_x86_64 --platform manylinux2014_x86_64 -d .whl \
#       taichi==1.7.4 dill colorama rich markdown-it-py mdurl pygments \
#       pytest iniconfig pluggy packaging
#
# (taichi 1.7.4 requires numpy, colorama, dill, rich; rich requires markdown-it-py, pygments;
#  markdown-it-py requires mdurl; pytest requires iniconfig, pluggy, packaging, pygments. Check with
#  `unzip -p .whl/taichi-*.whl '*/METADATA' | grep ^Requires-Dist`. imageio-ffmpeg stays out: the
#  render/video tests are not run here.)
#
# Run from the repo root:  bash benchmarks/gpu.sh        (outputs go to $OUT when set, else /tmp/gpu_out)
# Environment: DPIB_TEST_ARCH=cuda is exported for pytest; tests/conftest.py must read it
# (backend.init(os.environ.get("DPIB_TEST_ARCH", "cpu"), "f64")) for the tests to run on the GPU;
# until it does, they run on the CPU and the log says so.
# BEADS_BIG (default 2160000) and STEPS (default 2000) may be overridden.
set -u
cd "$(dirname "$0")/.."
OUT_DIR="${OUT:-/tmp/gpu_out}"
mkdir -p "$OUT_DIR"
SITE=/tmp/site
BEADS_BIG="${BEADS_BIG:-2160000}"
STEPS="${STEPS:-2000}"

{
  echo "== machine"; nvidia-smi || true; nproc; python3 --version
  ls .whl/*.whl || { echo "no wheels in .whl/ (see the top of benchmarks/gpu.sh)"; exit 2; }
  echo "== install"
  python3 -m pip install --no-index --no-deps --target "$SITE" .whl/*.whl 2>&1 | tail -2
} 2>&1 | tee "$OUT_DIR/gpu_setup.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || exit 2

export PYTHONPATH="$SITE:$PWD${PYTHONPATH:+:$PYTHONPATH}"
export TI_SKIP_VERSION_CHECK=ON
export DPIB_TEST_ARCH=cuda
export MPLBACKEND=Agg
unset TI_ARCH
python3 -c "import taichi as ti; ti.init(arch=ti.cuda, enable_fallback=False); print('taichi', ti.__version__, 'on', ti.lang.impl.current_cfg().arch)" \
  2>&1 | tee -a "$OUT_DIR/gpu_setup.log"

rc=0
echo "== tests (DPIB_TEST_ARCH=$DPIB_TEST_ARCH)"
grep -q DPIB_TEST_ARCH tests/conftest.py || echo "note: tests/conftest.py does not read DPIB_TEST_ARCH yet: these tests run on the CPU"
# -o addopts: the project's addopts ask for pytest-xdist workers (-n 2), which this machine has not
timeout 900 python3 -m pytest -q -p no:cacheprovider -o addopts="" -m "not slow" tests/validation/test_dem_collisions.py 2>&1 | tee "$OUT_DIR/gpu_tests.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || rc=1

echo "== benchmark, 32768 beads"
timeout 900 python3 benchmarks/dem_throughput.py --arch cuda --beads 32768 --steps "$STEPS" --no-lammps \
  --out-dir "$OUT_DIR" 2>&1 | tee "$OUT_DIR/gpu_bench_32768.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || rc=1

echo "== benchmark, $BEADS_BIG beads"
timeout 1800 python3 benchmarks/dem_throughput.py --arch cuda --beads "$BEADS_BIG" --steps "$STEPS" --no-lammps \
  --out-dir "$OUT_DIR" 2>&1 | tee "$OUT_DIR/gpu_bench_$BEADS_BIG.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || rc=1
echo "== done (rc $rc); outputs in $OUT_DIR"
exit $rc
