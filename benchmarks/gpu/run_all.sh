#!/usr/bin/env bash
# One device call: set up, run the test suite, benchmark against gsplat.
#
#   bash benchmarks/gpu/run_all.sh          (after stage_part.sh 0, 1, 2; see stage_part.sh)
#
# Steps (each guarded: a failure in one still lets the others run):
#   0. setup.sh (warp, gsplat, warpgs)                                   -> $OUT/setup.txt
#   .  gsplat's CUDA extension JIT build, in the background during (a)   -> $OUT/gsplat_build.txt
#   a. python -m pytest -q tests -x                                      -> $OUT/pytest.txt
#   b. bench_raster.py --device cuda --sizes 800x800 --gaussians 100000,300000 --channels 0,4 --gsplat
#                                                 -> $OUT/bench_raster_cuda.json, stdout in $OUT/bench.txt
# Time limits (seconds; the device allows 600 per command): TOTAL_BUDGET (default 570) is the deadline for
# the whole script; PYTEST_TIMEOUT (default 240) and GSPLAT_BUILD_TIMEOUT (default 330) cap those steps, and
# the benchmark gets what is left (it writes its JSON after every case, so a cut-off run keeps what it did).
# BENCH_ARGS overrides the benchmark's arguments; SKIP_PYTEST=1 / SKIP_BENCH=1 / NO_GSPLAT=1 skip steps.
# The Warp kernel cache lives in /root/.cache/warp (WARP_CACHE_PATH), torch extensions in the default
# ~/.cache/torch_extensions; both last only as long as the machine stays warm.
set -u
T0=$(date +%s)
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$REPO" || exit 1
OUT=${OUT:-$REPO/benchmarks/results/gpu_out}
mkdir -p "$OUT"
PY=${PYTHON:-python}
TOTAL_BUDGET=${TOTAL_BUDGET:-570}
PYTEST_TIMEOUT=${PYTEST_TIMEOUT:-240}
GSPLAT_BUILD_TIMEOUT=${GSPLAT_BUILD_TIMEOUT:-330}
BENCH_ARGS=${BENCH_ARGS:---device cuda --sizes 800x800 --gaussians 100000,300000 --channels 0,4 --warmup 10 --iters 50 --time-budget 20}
elapsed() { echo $(( $(date +%s) - T0 )); }
left() { echo $(( TOTAL_BUDGET - $(elapsed) )); }
declare -A STATUS

# ---------------------------------------------------------------- 0. setup
echo "=== [$(elapsed)s] setup"
set -o pipefail
bash benchmarks/gpu/setup.sh 2>&1 | tee "$OUT/setup.txt"
STATUS[setup]=$?
set +o pipefail
# shellcheck disable=SC1091
[ -f "${WP_DIR:-/root/wp}/env.sh" ] && . "${WP_DIR:-/root/wp}/env.sh"
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/root/.cache/warp} PYTHONUNBUFFERED=1
export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-9.0} MAX_JOBS=${MAX_JOBS:-$(nproc)}
mkdir -p "$WARP_CACHE_PATH"

# ---------------------------------------------------------------- gsplat build (background)
GS_PID=""
if [ "${NO_GSPLAT:-0}" != 1 ] && [ "${SKIP_BENCH:-0}" != 1 ] \
   && $PY -c "import gsplat" >/dev/null 2>&1; then
    echo "=== [$(elapsed)s] gsplat CUDA extension build in the background (MAX_JOBS=$MAX_JOBS, arch $TORCH_CUDA_ARCH_LIST)"
    ( cd /tmp && timeout "$GSPLAT_BUILD_TIMEOUT" $PY -c "
import time; t = time.time()
from gsplat.cuda._backend import _C
assert _C is not None, 'gsplat: _C is None (no CUDA toolkit found?)'
print('GSPLAT_BUILD_OK', round(time.time() - t, 1), 's', _C.__file__)
" ) > "$OUT/gsplat_build.txt" 2>&1 &
    GS_PID=$!
else
    echo "=== gsplat: not importable or disabled; benchmark runs without it" | tee "$OUT/gsplat_build.txt"
fi

# ---------------------------------------------------------------- a. tests
if [ "${SKIP_PYTEST:-0}" = 1 ]; then
    STATUS[pytest]=skipped
else
    t=$PYTEST_TIMEOUT; [ "$(left)" -lt "$t" ] && t=$(left)
    echo "=== [$(elapsed)s] pytest (timeout ${t}s)"
    set -o pipefail
    timeout "$t" $PY -m pytest -q tests -p no:cacheprovider ${PYTEST_ARGS:-} 2>&1 | tee "$OUT/pytest.txt"
    STATUS[pytest]=$?
    set +o pipefail
    [ "${STATUS[pytest]}" = 124 ] && echo "pytest: TIMED OUT after ${t}s" | tee -a "$OUT/pytest.txt"
fi

# ---------------------------------------------------------------- b. benchmark
GS_FLAG=""
if [ -n "$GS_PID" ]; then
    echo "=== [$(elapsed)s] waiting for the gsplat build"
    wait "$GS_PID"; gs_rc=$?
    cat "$OUT/gsplat_build.txt" | tail -5
    if grep -q GSPLAT_BUILD_OK "$OUT/gsplat_build.txt"; then GS_FLAG=--gsplat; STATUS[gsplat_build]=0
    else STATUS[gsplat_build]=$gs_rc; echo "gsplat build failed (rc $gs_rc): benchmarking without gsplat"; fi
fi
if [ "${SKIP_BENCH:-0}" = 1 ]; then
    STATUS[bench]=skipped
else
    t=$(left); [ "$t" -lt 30 ] && t=30
    echo "=== [$(elapsed)s] bench_raster (timeout ${t}s): $BENCH_ARGS $GS_FLAG"
    set -o pipefail
    # shellcheck disable=SC2086
    timeout "$t" $PY benchmarks/bench_raster.py $BENCH_ARGS $GS_FLAG --json "$OUT/bench_raster_cuda.json" 2>&1 \
        | tee "$OUT/bench.txt"
    STATUS[bench]=$?
    set +o pipefail
    [ "${STATUS[bench]}" = 124 ] && echo "bench: TIMED OUT after ${t}s (partial JSON kept)" | tee -a "$OUT/bench.txt"
fi

# ---------------------------------------------------------------- summary
echo
echo "=== [$(elapsed)s] summary (exit codes; 124 = timed out)"
for k in setup gsplat_build pytest bench; do echo "  $k: ${STATUS[$k]:-n/a}"; done
[ -f "$OUT/pytest.txt" ] && { echo "  pytest tail:"; tail -3 "$OUT/pytest.txt" | sed 's/^/    /'; }
if [ -f "$OUT/bench.txt" ]; then
    echo "  bench table:"
    sed -n '/^== summary/,$p' "$OUT/bench.txt" | sed 's/^/    /'
fi
echo "  files in \$OUT: $(ls "$OUT" | tr '\n' ' ')"
rc=0
for k in setup pytest bench; do
    case "${STATUS[$k]:-0}" in 0|skipped) ;; *) rc=1 ;; esac
done
exit $rc
