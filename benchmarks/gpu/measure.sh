#!/usr/bin/env bash
# GPU measurements in one device call after stage_part.sh 0/1/2 (see stage_part.sh): CUDA kernel tests,
# host-vs-device profile of a training step, rasterizer vs gsplat with the per-stage table, deterministic-mode
# cost, auto-vs-off quality at GPU scale, training throughput at 800x800, a CUDA run-time-vs-error sweep.
# Everything lands under $OUT; each step is capped by what is left of DEADLINE seconds (default 420), so a
# slow step cannot eat the whole call.
#
#   STEPS="diag tests profile det quality raster reuseoff hostab host hostops timeline ab tight rte trace train render trainab rprofile" bash benchmarks/gpu/measure.sh   (in this order)
set -u
T0=$(date +%s)
cd "$(dirname "$0")/../.."
# the device tool returns only a few files: steps write under /tmp/measure (outside $OUT), packed into
# $OUT/results.tgz after each step, so a call cut short still returns what finished, as the only file
FINAL=${OUT:-/tmp/out}; OUT=/tmp/measure; rm -rf "$OUT"; mkdir -p "$OUT" "$FINAL"
pack() { tar czf "$FINAL/.results.tgz" -C "$OUT" . && mv -f "$FINAL/.results.tgz" "$FINAL/results.tgz"; }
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
# every step runs the defaults unless a switch is given (WARPGS_FAST_EXP=1: the blend's fast falloff
# exponential, kernels/blend.py FAST_EXP, opt-in: its full-schedule PSNR within the spread but lower on average,
# session 21); a failing CUDA test turns its path off for the steps after the tests
export WARPGS_FUSED_ADAM=${WARPGS_FUSED_ADAM:-1}
export WARPGS_FAST_EXP=${WARPGS_FAST_EXP:-0}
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
# one built-in 800x800 scene for the profile and train steps (generating it takes ~30 s on 16 cores)
SCENE=/root/wp/scene_${PROFILE_SIZE:-800}_${VIEWS:-100}
if { has diag || has profile || has trace || has train || has render || has trainab; } && [ ! -f "$SCENE/transforms_train.json" ]; then
    say "generating $SCENE"
    timeout "$(cap 150)" python -c "
import sys; from warpgs.data_tools.synthetic import generate
generate(sys.argv[1] + '.tmp', 'reflective', width=int(sys.argv[2]), height=int(sys.argv[2]), n_train=int(sys.argv[3]))
" "$SCENE" "${PROFILE_SIZE:-800}" "${VIEWS:-100}" > "$OUT/scene.txt" 2>&1 && rm -rf "$SCENE" && mv "$SCENE.tmp" "$SCENE"
    say "scene: $(ls "$SCENE/train" 2>/dev/null | wc -l) files"
fi
pack
if has diag; then
    say "binning diagnostic (Warp verifies every launch)"
    WARPGS_VERIFY_CUDA=1 timeout "$(cap 120)" python benchmarks/gpu/diag_binning.py "$SCENE" --steps ${DIAG_STEPS:-30} --json "$OUT/diag_binning.json" \
        > "$OUT/diag.txt" 2>&1; echo "rc $?"; quiet < "$OUT/diag.txt" | tail -6
fi
pack
if has tests; then
    say "pytest cuda (kernels)"
    timeout "$(cap 150)" python -m pytest -q -p no:cacheprovider -k cuda ${TEST_FILES:-tests/test_rasterize.py \
        tests/test_adam.py tests/test_sh_adjoint.py tests/test_hard_cases.py tests/test_deferred.py tests/test_densify_stats.py tests/test_projection.py \
        tests/test_coarse_to_fine.py tests/test_fixed_order_adjoint.py tests/test_binning.py tests/test_reuse.py \
        tests/test_loss.py} > "$OUT/pytest.txt" 2>&1; echo "rc $?"; tail -3 "$OUT/pytest.txt"
    off_if_failed() {  # $1: test file, $2: the switch its failure turns off
        grep -q "^FAILED.*$1" "$OUT/pytest.txt" && { export "$2=0"; say "$1 failed: $2=0 from here on"; }
    }
    off_if_failed test_adam.py WARPGS_FUSED_ADAM
    off_if_failed test_sh_adjoint.py WARPGS_SPLIT_SH_ADJOINT
    # the blend's fast falloff exponential (kernels/blend.py FAST_EXP): failed blend tests that pass with the
    # accurate one turn it off for the steps that follow
    FAILED_BLEND=$(grep -o "^FAILED tests/test_\(rasterize\|hard_cases\|deferred\)\.py::[^ ]*" "$OUT/pytest.txt" | cut -c8- | head -8)
    if [ -n "$FAILED_BLEND" ]; then
        WARPGS_FAST_EXP=0 timeout "$(cap 90)" python -m pytest -q -p no:cacheprovider $FAILED_BLEND \
            > "$OUT/pytest_accurate_exp.txt" 2>&1 && { export WARPGS_FAST_EXP=0; say "blend tests pass only with the accurate exp: WARPGS_FAST_EXP=0 from here on"; }
        tail -2 "$OUT/pytest_accurate_exp.txt"
    fi
    # a wrong shared-batch blend (the staged quads, the reduce-scatter adjoint) must not spoil the steps that
    # follow: they take the global loads (warpgs/rasterize.py SHARED_BATCHES; correct, slower)
    if grep -q "^FAILED.*shared_batches" "$OUT/pytest.txt"; then
        export WARPGS_SHARED_BATCHES=0; say "shared-batch test failed: WARPGS_SHARED_BATCHES=0 from here on"
        grep "^FAILED\|^E  *AssertionError" "$OUT/pytest.txt" | head -8
    fi
fi
pack
if has profile; then
    say "profile a training step (host vs device)"
    timeout "$(cap ${PROFILE_CAP:-150})" python benchmarks/profile_train.py --device cuda --data "$SCENE" --steps 100 --json "$OUT/profile_train_cuda.json" > "$OUT/profile.txt" 2>&1
    grep "^==\|^ *[0-9.]* ms \|^periodic" "$OUT/profile.txt" | head -50
fi
pack
if has det; then
    B="--device cuda --sizes 800x800 --gaussians 300000 --channels 0 --warmup 5 --iters 20 --no-memory --time-budget 5"
    say "raster default vs deterministic"
    timeout "$(cap 45)" python benchmarks/bench_raster.py $B --json "$OUT/raster_default.json" 2>&1 | quiet | grep -A3 "^device" | tail -4
    timeout "$(cap 60)" python benchmarks/bench_raster.py $B --deterministic --json "$OUT/raster_det.json" 2>&1 | quiet | grep -A3 "^device" | tail -4
fi
pack
if has quality; then
    say "quality auto vs off at GPU scale"
    timeout "$(cap ${QUALITY_CAP:-240})" python benchmarks/quality_builtin.py --device cuda ${QUALITY_ARGS:---size 400 \
        --preset synthetic --iterations 12000 --train-views 100 --scenes reflective} --out "$OUT" --tag cuda \
        --work /tmp/qb > "$OUT/quality.txt" 2>&1
    grep "^RUN\|^reflective\|^diffuse\|^bar" "$OUT/quality.txt" | cut -c1-600
fi
pack
raster_run() {  # bench_raster.py at 800x800 with the per-stage pipeline; $1: file-name suffix, then extra flags
    local tag=$1; shift
    timeout "$(cap 120)" python benchmarks/bench_raster.py --device cuda --sizes 800x800 \
        --gaussians ${RASTER_N:-300000} --channels 0,4 "$@" --pipeline --warmup 10 --iters 50 --time-budget 5 \
        --json "$OUT/bench_raster_cuda$tag.json" > "$OUT/raster$tag.txt" 2>&1
}
if has raster; then
    [ -n "$GS_PID" ] && { say "waiting for gsplat build"; wait "$GS_PID"; tail -1 "$OUT/gsplat_build.txt"; }
    GS=""; grep -q GSPLAT_BUILD_OK "$OUT/gsplat_build.txt" 2>/dev/null && GS=--gsplat
    say "raster $GS + stages"
    raster_run "" $GS
    quiet < "$OUT/raster.txt" | tail -30
fi
pack
if has reuseoff; then  # the same run with recorded launches and pooled buffers off (kernels/reuse.py)
    say "raster, host reuse off"
    WARPGS_HOST_REUSE=0 raster_run _reuse_off
    quiet < "$OUT/raster_reuse_off.txt" | grep "pipeline\|^  cuda" | tail -4
fi
pack
if has hostab; then  # host cost of a tiny f+b, host reuse off / on (seconds)
    say "host cost, reuse off/on"
    timeout "$(cap 60)" python benchmarks/bench_host.py --device cuda --json "$OUT/bench_host_cuda.json" > "$OUT/hostab.txt" 2>&1
    quiet < "$OUT/hostab.txt" | tail -5
fi
pack
if has host; then
    say "host-time profile of the rasterizer f+b (cProfile)"
    timeout "$(cap 90)" python benchmarks/gpu/diag_host.py --device cuda --gaussians ${RASTER_N:-300000} --size 800 \
        --iters 50 > "$OUT/host.txt" 2>&1
    quiet < "$OUT/host.txt" | head -45
fi
pack
if has hostops; then  # the host cost of each kind of operation (conversions, buffers, launches, sort, readback)
    say "host cost per operation"
    timeout "$(cap 90)" python benchmarks/gpu/diag_host_ops.py --device cuda --json "$OUT/diag_host_ops_cuda.json" \
        > "$OUT/hostops.txt" 2>&1
    quiet < "$OUT/hostops.txt" | tail -20
fi
pack
if has timeline; then  # when each launch, sort, the readback happen on the host, and when the GPU gets through them
    say "host/device timeline of one f+b"
    timeout "$(cap 90)" python benchmarks/gpu/diag_timeline.py --device cuda --gaussians ${RASTER_N:-300000} --size 800 \
        --json "$OUT/diag_timeline_cuda.json" > "$OUT/timeline.txt" 2>&1
    quiet < "$OUT/timeline.txt" | head -60
fi
pack
if has ab; then
    say "blend variants A/B (shared batches vs packed rows, host reuse) + host/device split of the rasterizer f+b"
    timeout "$(cap 150)" python benchmarks/bench_blend_ab.py --device cuda --size 800 --gaussians ${RASTER_N:-300000} \
        --channels ${AB_CHANNELS:-0,4} --rounds 3 --iters 20 --json "$OUT/bench_blend_ab_cuda.json" \
        --variants ${AB_VARIANTS:-batched,global,batched_geometry,noreuse} > "$OUT/ab.txt" 2>&1
    quiet < "$OUT/ab.txt" | grep "^C=" | cut -c1-150
    if [ -n "${AB_PICK_SCATTER:-}" ] && [ "${WARPGS_LANE_SCATTER:-1}" != 0 ]; then  # the training steps that follow take the faster adjoint reduction
        PICK=$(python -c "
import json, sys
rows = json.load(open(sys.argv[1]))['rows']
fb = {r['variant']: r['fb_ms'] for r in rows if r['channels'] == max(x['channels'] for x in rows)}
print('0' if fb.get('lanesums', 1e9) < fb.get('batched', 1e9) else '1')" "$OUT/bench_blend_ab_cuda.json" 2>/dev/null || echo 1)
        export WARPGS_LANE_SCATTER=$PICK; say "WARPGS_LANE_SCATTER=$PICK for the steps that follow"
    fi
fi
pack
if has tight; then
    say "binning: whole-rectangle vs tight, depth+tile sort vs one 64-bit-key sort"
    timeout "$(cap 90)" python benchmarks/bench_binning.py --device cuda --size 800 --gaussians 300000 --tile-sizes ${TIGHT_TILES:-16} --key64 \
        --repeats 10 --json "$OUT/bench_binning_cuda.json" > "$OUT/tight.txt" 2>&1
    quiet < "$OUT/tight.txt" | tail -12
fi
pack
if has rte; then
    say "run time vs error"
    timeout "$(cap ${RTE_CAP:-150})" python benchmarks/run_time_vs_error.py --device cuda ${RTE_ARGS:---sizes 200 --iterations 1000,3000} \
        --views 60 --json "$OUT/run_time_vs_error_cuda.json" > "$OUT/rte.txt" 2>&1
    quiet < "$OUT/rte.txt" | tail -8
fi
pack
if has trace; then
    say "trace a training run"
    timeout -k 10 "$(cap ${TRACE_CAP:-200})" python benchmarks/train_trace.py --device cuda --data "$SCENE" \
        --out "$OUT/trace" ${TRACE_ARGS:---until 36000 --every 500 --snapshots 12000,18000,23500,24400,26000,30500,36000} \
        > "$OUT/trace.txt" 2>&1
    quiet < "$OUT/trace.txt" | cut -c1-260 | awk 'NR % 4 == 0' | tail -20
fi
pack
if has train; then
    say "train 800x800"
    # SIGINT at the cap: the runner checkpoints and bench_train reports the iterations done so far
    rm -rf /root/wp/train_run
    timeout -s INT -k 30 "$(cap ${TRAIN_CAP:-160})" python benchmarks/bench_train.py --device cuda --data "$SCENE" \
        ${TRAIN_ITERS:+--iterations $TRAIN_ITERS} ${TRAIN_ARGS:-} --json "$OUT/bench_train_cuda.json" --work /root/wp/train_run \
        > "$OUT/train.txt" 2>&1
    quiet < "$OUT/train.txt" | tail -12
fi
pack
if has render; then  # render-only speed of the train step's scene (its run kept on the machine): deferred vs colour
    say "render only, the trained scene"
    timeout "$(cap ${RENDER_CAP:-90})" python benchmarks/bench_render.py --ckpt /root/wp/train_run/run --data "$SCENE" \
        --device cuda --json "$OUT/bench_render_cuda.json" > "$OUT/render.txt" 2>&1
    quiet < "$OUT/render.txt" | tail -5
fi
pack
if has trainab; then  # quality A/B: several training runs at once on the one GPU (their speeds are not comparable)
    # TRAINAB_ARMS: ';'-separated env settings, one run each (default: the accurate and the fast exp, twice each,
    # so the spread within an arm is seen next to the gap between arms); TRAINAB_ITERS: each run's schedule (the
    # preset scaled to it, default half the synthetic one)
    IFS=';' read -r -a ARMS <<< "${TRAINAB_ARMS:-WARPGS_FAST_EXP=0;WARPGS_FAST_EXP=0;WARPGS_FAST_EXP=1;WARPGS_FAST_EXP=1}"
    say "train A/B (${#ARMS[@]} runs at once, to iteration ${TRAINAB_ITERS:-30500}): ${ARMS[*]}"
    PIDS=()
    for i in "${!ARMS[@]}"; do
        rm -rf "/root/wp/trainab_$i"
        env ${ARMS[$i]} timeout -s INT -k 30 "$(cap ${TRAIN_CAP:-400})" python benchmarks/bench_train.py --device cuda \
            --data "$SCENE" --iterations ${TRAINAB_ITERS:-30500} ${TRAIN_ARGS:-} --json "$OUT/bench_trainab_$i.json" \
            --work "/root/wp/trainab_$i" > "$OUT/trainab_$i.txt" 2>&1 &
        PIDS+=($!)
    done
    for i in "${!ARMS[@]}"; do
        wait "${PIDS[$i]}"; echo "arm $i (${ARMS[$i]}) rc $?: $(quiet < "$OUT/trainab_$i.txt" | grep "test PSNR\|^device" | tr '\n' ' ')"
    done
fi
pack
if has rprofile; then  # a refinement step of the train step's run (its checkpoint at RPROFILE_AT, kept on the machine)
    CK=/root/wp/train_run/run/checkpoints/ckpt_$(printf %08d ${RPROFILE_AT:-40000}).npz
    say "profile a refinement step ($CK)"
    timeout "$(cap ${PROFILE_CAP:-150})" python benchmarks/profile_train.py --device cuda --data "$SCENE" --ckpt "$CK" \
        --frozen --steps 100 --warmup 10 --json "$OUT/profile_train_cuda_refinement.json" > "$OUT/rprofile.txt" 2>&1
    grep "^==\|^ *[0-9.]* ms \|^periodic" "$OUT/rprofile.txt" | head -50
fi
pack
say "done"
pack
