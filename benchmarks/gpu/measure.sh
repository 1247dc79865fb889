#!/usr/bin/env bash
# GPU measurements in one device call after stage_part.sh 0 .. 3 (see stage_part.sh): the CUDA tests, the
# rasterizer against gsplat with the per-stage table, one densification, one normal propagation and the
# reflection decision's evaluation at 300k Gaussians, the deterministic mode's cost, auto-vs-off quality at GPU scale, the CUDA
# run-time-vs-error sweep, training throughput at 800x800 and render-only speed of the trained scene. Each
# step is capped by what is left of DEADLINE seconds (default 420), so a slow step cannot eat the whole call.
#
#   STEPS="tests raster densify propagation decision det quality rte train render" COMMIT=$(git rev-parse --short=12 HEAD) \
#       bash benchmarks/gpu/measure.sh
#
# Every benchmark appends its row to $OUT/rows/<benchmark>.jsonl (the rows of benchmarks/results/, with COMMIT
# filled in where the copied tree has no git); the logs go with them. Afterwards, on the development machine:
#
#   for f in FILES_AT/rows/*.jsonl; do cat "$f" >> benchmarks/results/$(basename "$f"); done
#
# The kernels run with their default KernelOptions (warpgs.kernels.options); RASTER_ARGS, TRAIN_ARGS, ... add
# benchmark flags.
set -u
T0=$(date +%s)
cd "$(dirname "$0")/../.."
# the device tool returns only a few files: steps write under /tmp/measure (outside $OUT), packed into
# $OUT/results.tgz after each step, so a call cut short still returns what finished, as the only file
FINAL=${OUT:-/tmp/out}; OUT=/tmp/measure; rm -rf "$OUT"; mkdir -p "$OUT/rows" "$FINAL"
ROWS=$OUT/rows
fill_commit() {  # rows written without a git checkout get the COMMIT given
    [ -n "${COMMIT:-}" ] || return 0
    python - "$COMMIT" "$ROWS"/*.jsonl <<'PY' 2>/dev/null || true
import json, sys
commit, paths = sys.argv[1], sys.argv[2:]
for p in paths:
    rows = [json.loads(x) for x in open(p) if x.strip()]
    with open(p, "w") as f:
        for r in rows:
            r["commit"] = r.get("commit") or commit
            f.write(json.dumps(r, sort_keys=True, default=str) + "\n")
PY
}
pack() { fill_commit; tar czf "$FINAL/.results.tgz" -C "$OUT" . && mv -f "$FINAL/.results.tgz" "$FINAL/results.tgz"; }
STEPS=${STEPS:-tests raster train det rte}
DEADLINE=${DEADLINE:-420}
left() { echo $(( DEADLINE - ($(date +%s) - T0) )); }
cap() { local l; l=$(left); [ "$1" -lt "$l" ] && echo "$1" || echo "$l"; }
say() { echo "== [$(( $(date +%s) - T0 )) s] $*"; }
has() { case " $STEPS " in *" $1 "*) [ "$(left)" -gt 20 ]; return;; esac; return 1; }
quiet() { grep -v "^Warp\|^ *Devices\|^ *\"cu\|^ *\"cpu\|Kernel cache\|CUDA Toolkit\|/root/.cache\|Warning"; }

bash benchmarks/gpu/setup.sh > "$OUT/setup.txt" 2>&1 || { tail -20 "$OUT/setup.txt"; exit 1; }
. /root/wp/env.sh
# the image's pip reports openexr as installed but has no OpenEXR module: a private target dir works
[ -f /root/wp/exr/Imath.py ] || pip install -q --no-deps --no-index --target /root/wp/exr .whl/openexr-*.whl \
    >> "$OUT/setup.txt" 2>&1
export PYTHONPATH=/root/wp/exr${PYTHONPATH:+:$PYTHONPATH}
export WARP_CACHE_PATH=/root/.cache/warp PYTHONUNBUFFERED=1 TORCH_CUDA_ARCH_LIST=9.0 MAX_JOBS=12
nvidia-smi -L | tee "$OUT/gpu.txt"
say "setup done"

GS_PID=""
if has raster; then  # gsplat's CUDA extension JIT-builds (~2 min) while the tests run
    ( cd /tmp && timeout 300 python -c "
import time; t = time.time()
from gsplat.cuda._backend import _C
assert _C is not None
print('GSPLAT_BUILD_OK', round(time.time() - t, 1), 's')" ) > "$OUT/gsplat_build.txt" 2>&1 &
    GS_PID=$!
fi
# one built-in 800x800 scene for the train and render steps (generating it takes ~30 s on 16 cores)
SCENE=/root/wp/scene_${SCENE_SIZE:-800}_${VIEWS:-100}
if { has train || has render; } && [ ! -f "$SCENE/transforms_train.json" ]; then
    say "generating $SCENE"
    timeout "$(cap 150)" python -c "
import sys; from warpgs.data_tools.synthetic import generate
generate(sys.argv[1] + '.tmp', 'reflective', width=int(sys.argv[2]), height=int(sys.argv[2]), n_train=int(sys.argv[3]))
" "$SCENE" "${SCENE_SIZE:-800}" "${VIEWS:-100}" > "$OUT/scene.txt" 2>&1 && rm -rf "$SCENE" && mv "$SCENE.tmp" "$SCENE"
    say "scene: $(ls "$SCENE/train" 2>/dev/null | wc -l) files"
fi
pack
CUDA_TESTS="tests/test_rasterize.py tests/test_fixed_order_adjoint.py tests/test_reuse.py tests/test_adam.py
    tests/test_sh_adjoint.py tests/test_hard_cases.py tests/test_deferred.py tests/test_densify_stats.py
    tests/test_projection.py tests/test_coarse_to_fine.py tests/test_binning.py tests/test_loss.py tests/test_order.py
    tests/test_envmap.py tests/test_end_to_end.py tests/test_evidence.py tests/test_propagation.py"
if has tests; then  # the CUDA variants of every test file with one (TEST_FILES: others, e.g. tests/stress)
    say "pytest cuda"
    timeout "$(cap ${TESTS_CAP:-200})" python -m pytest -q -p no:cacheprovider -k cuda ${TEST_FILES:-$CUDA_TESTS} \
        > "$OUT/pytest.txt" 2>&1; echo "rc $?"; tail -3 "$OUT/pytest.txt"
    grep "^FAILED\|^E  *AssertionError" "$OUT/pytest.txt" | head -8
fi
pack
if has det; then
    B="--device cuda --sizes 800x800 --gaussians 300000 --channels 0 --warmup 5 --iters 20 --no-memory --time-budget 5"
    say "raster default vs deterministic"
    timeout "$(cap 45)" python benchmarks/bench_raster.py $B --results "$ROWS/bench_raster.jsonl" 2>&1 | quiet \
        | grep -A3 "^device" | tail -4
    timeout "$(cap 60)" python benchmarks/bench_raster.py $B --deterministic --results "$ROWS/bench_raster.jsonl" 2>&1 \
        | quiet | grep -A3 "^device" | tail -4
fi
pack
if has quality; then
    say "quality auto vs off at GPU scale"
    timeout "$(cap ${QUALITY_CAP:-240})" python benchmarks/quality_builtin.py --device cuda ${QUALITY_ARGS:---size 400 \
        --preset synthetic --iterations 12000 --train-views 100 --scenes reflective} --results "$ROWS/quality_builtin.jsonl" \
        --work /tmp/qb > "$OUT/quality.txt" 2>&1
    grep "^RUN\|^reflective\|^diffuse\|^bar" "$OUT/quality.txt" | cut -c1-600
fi
pack
if has raster; then  # bench_raster.py at 800x800 with the per-stage pipeline, against gsplat when it built
    [ -n "$GS_PID" ] && { say "waiting for gsplat build"; wait "$GS_PID"; tail -1 "$OUT/gsplat_build.txt"; }
    GS=""; grep -q GSPLAT_BUILD_OK "$OUT/gsplat_build.txt" 2>/dev/null && GS=--gsplat
    say "raster $GS + stages"
    timeout "$(cap 120)" python benchmarks/bench_raster.py --device cuda --sizes 800x800 \
        --gaussians ${RASTER_N:-300000} --channels 0,4 $GS --pipeline --warmup 10 --iters 50 --time-budget 5 \
        ${RASTER_ARGS:-} --results "$ROWS/bench_raster.jsonl" > "$OUT/raster.txt" 2>&1
    quiet < "$OUT/raster.txt" | tail -30
fi
pack
event_bench() {  # STEP CAP TITLE [BENCH [ARGS...]]: benchmarks/bench_BENCH.py (default: STEP) on CUDA, 300k Gaussians
    local step=$1 limit=$2 title=$3 bench=${4:-$1}
    has "$step" || return 0
    shift $(( $# < 4 ? $# : 4 ))
    say "$title"
    timeout "$(cap "$limit")" python "benchmarks/bench_$bench.py" --device cuda --results "$ROWS/bench_$bench.jsonl" \
        "$@" > "$OUT/$step.txt" 2>&1
    quiet < "$OUT/$step.txt" | tail -3
}
event_bench densify 120 "densification, 300k Gaussians"; pack
event_bench propagation 120 "normal propagation, 300k Gaussians" densify --op propagation; pack
event_bench decision 150 "the reflection decision's evaluation, 300k Gaussians at 800x800"; pack
if has rte; then
    say "run time vs error"
    timeout "$(cap ${RTE_CAP:-150})" python benchmarks/run_time_vs_error.py --device cuda ${RTE_ARGS:---sizes 200 --iterations 1000,3000} \
        --views 60 --results "$ROWS/run_time_vs_error.jsonl" --plot "$OUT/run_time_vs_error_cuda.png" > "$OUT/rte.txt" 2>&1
    quiet < "$OUT/rte.txt" | tail -8
fi
pack
if has train; then
    say "train 800x800"
    # SIGINT at the cap: the runner checkpoints and bench_train reports the iterations done so far
    rm -rf /root/wp/train_run
    timeout -s INT -k 30 "$(cap ${TRAIN_CAP:-160})" python benchmarks/bench_train.py --device cuda --data "$SCENE" \
        ${TRAIN_ITERS:+--iterations $TRAIN_ITERS} ${TRAIN_ARGS:-} --results "$ROWS/bench_train.jsonl" \
        --work /root/wp/train_run > "$OUT/train.txt" 2>&1
    quiet < "$OUT/train.txt" | tail -12
fi
pack
if has render; then  # render-only speed of the train step's scene (its run kept on the machine): deferred vs colour
    say "render only, the trained scene"
    timeout "$(cap ${RENDER_CAP:-90})" python benchmarks/bench_render.py --ckpt /root/wp/train_run/run --data "$SCENE" \
        --device cuda --results "$ROWS/bench_render.jsonl" > "$OUT/render.txt" 2>&1
    quiet < "$OUT/render.txt" | tail -5
fi
pack
say "done"
pack
