#!/usr/bin/env bash
# The authors' code (github gapszju/3DGS-DR, HEAD e285f6b) as a benchmark peer, built and run from a copy that
# you give. Its licence is non-commercial: none of its code is in this repository; `build` edits YOUR copy.
#
#   dr_authors.sh build  SRC          edits for today's toolchain (dr_helper.py patch), plyfile from $WHEELS, its
#                                     four CUDA extensions (pip, built at once) into $DR_SITE; idempotent
#   dr_authors.sh patch  SRC [--check]  the edits alone (--check: say what would change)
#   dr_authors.sh train  SRC DATA OUT --shiny|--nerf-synthetic [--iterations N] [-- TRAIN_PY_ARGS...]
#   dr_authors.sh render SRC OUT [--iteration N|all|latest] [--data DIR] [--views N]
#
# train runs its train.py with its own settings for each kind of data (its train.sh):
#   --shiny           --eval --iterations 61000 --white_background    (its Shiny Blender line: the physically based set)
#   --nerf-synthetic  the same and --densification_interval_when_prop 100   (its NeRF-synthetic line: lego)
# --iterations N replaces 61000 (its schedule does not scale: N iterations are the first N of the full run);
# after `--`, arguments go to train.py as they are (e.g. --save_iterations 3000 6000 9000). It writes OUT/train.log
# and OUT/timing.json (wall time, training-loop time, iterations, it/s, Gaussians, its own test PSNRs).
# render writes OUT/test/ours_<it>/renders/{rgb,normal}/<index>.png, gt/ and views.json for score_renders.py
# (--views N: the first N test views, into OUT/test_first<N>/: a curve at many iterations on the views that
# warpgs's periodic evaluation uses).
#
# Environment: PYTHON (python), WHEELS (the repository's .whl/, holding plyfile-*.whl), DR_SITE (SRC/.dr_site:
# the builds, and env.sh), TORCH_CUDA_ARCH_LIST (9.0), MAX_JOBS (4, per extension). Exit status 2: bad arguments
# (one "warpgs: error:" line); 1: a build or a training failed.
set -u
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
HELPER=$HERE/dr_helper.py
PY=${PYTHON:-python}
WHEELS=${WHEELS:-$REPO/.whl}
EXTENSIONS="diff-gaussian-rasterization_c3 diff-gaussian-rasterization_c7 simple-knn cubemapencoder"
export PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1

die() { echo "warpgs: error: $*" >&2; exit 2; }
fail() { echo "dr_authors.sh: $*" >&2; exit 1; }
usage() { { echo "usage:"; sed -n '5,10p' "$0" | sed 's/^#//'; } >&2; exit 2; }
module_of() {  # the compiled module each extension must provide
    case $1 in
        diff-gaussian-rasterization_c3) echo diff_gaussian_rasterization_c3._C;;
        diff-gaussian-rasterization_c7) echo diff_gaussian_rasterization_c7._C;;
        simple-knn) echo simple_knn._C;;
        cubemapencoder) echo _cubemapencoder;;
    esac
}
src_dir() {
    [ -d "$1" ] || die "$1: no such folder"
    [ -f "$1/train.py" ] && [ -d "$1/submodules" ] \
        || die "$1: not a copy of the authors' code (github gapszju/3DGS-DR): no train.py or submodules/"
    (cd "$1" && pwd)
}
site_of() { echo "${DR_SITE:-$1/.dr_site}"; }
path_of() { local p="" m; for m in plyfile $EXTENSIONS; do p="$p${p:+:}$1/$m"; done; echo "$p"; }
importable() {  # SITE MODULE: imports with torch loaded first (the extensions link against it)
    (cd /tmp && PYTHONPATH=$(path_of "$1") "$PY" -c "import torch, importlib; importlib.import_module('$2')") \
        >/dev/null 2>&1
}
need_built() {
    [ -f "$(site_of "$1")/env.sh" ] || die "$1: not built for this machine: run dr_authors.sh build $1 first"
}
abs_dir() { mkdir -p "$1" && (cd "$1" && pwd); }

cmd_patch() {
    [ $# -eq 1 ] || { [ $# -eq 2 ] && [ "$2" = --check ]; } || usage
    local src; src=$(src_dir "$1") || exit 2; shift
    "$PY" "$HELPER" patch "$src" "$@"
}

cmd_build() {
    [ $# -eq 1 ] || usage
    local src site t0 m missing whl pids=() names=() i rc=0
    src=$(src_dir "$1") || exit 2
    site=$(site_of "$src"); t0=$(date +%s)
    echo "[build] edits to $src"
    "$PY" "$HELPER" patch "$src" || exit $?
    mkdir -p "$site"
    if ! importable "$site" plyfile; then
        whl=$(ls "$WHEELS"/plyfile-*.whl 2>/dev/null | head -1)
        [ -n "$whl" ] || die "no plyfile-*.whl in $WHEELS (the GPU machine has no network: carry the wheel)"
        "$PY" -m pip install -q --no-index --no-deps --no-compile --upgrade --target "$site/plyfile" "$whl" \
            || fail "could not install $whl"
    fi
    missing=$(cd /tmp && PYTHONPATH=$(path_of "$site") "$PY" -c "
import importlib.util
print(' '.join(m for m in ('torch', 'torchvision', 'numpy', 'PIL', 'cv2', 'tqdm', 'plyfile')
               if importlib.util.find_spec(m) is None))")
    [ -z "$missing" ] || fail "python packages missing here: $missing (carry their wheels)"
    command -v nvcc >/dev/null || fail "nvcc not found: its CUDA extensions need CUDA's compiler"
    export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-9.0} MAX_JOBS=${MAX_JOBS:-4}
    for m in $EXTENSIONS; do
        if importable "$site" "$(module_of "$m")"; then echo "[build] $m: already built"; continue; fi
        echo "[build] $m: building (log $site/build_$m.log)"
        "$PY" -m pip install --no-build-isolation --no-deps --no-index --no-cache-dir --upgrade \
            --target "$site/$m" "$src/submodules/$m" > "$site/build_$m.log" 2>&1 &
        pids+=($!); names+=("$m")
    done
    for i in "${!pids[@]}"; do
        if ! wait "${pids[$i]}"; then
            echo "[build] ${names[$i]} FAILED:"; tail -25 "$site/build_${names[$i]}.log"; rc=1
        fi
    done
    [ $rc = 0 ] || fail "building the CUDA extensions failed"
    for m in $EXTENSIONS; do
        importable "$site" "$(module_of "$m")" || fail "$(module_of "$m") does not import after the build ($site)"
    done
    echo "export PYTHONPATH=$(path_of "$site")\${PYTHONPATH:+:\$PYTHONPATH}" > "$site/env.sh"
    echo "[build] done in $(( $(date +%s) - t0 )) s: $site (source $site/env.sh to use it)"
}

cmd_train() {
    [ $# -ge 3 ] || usage
    local src data out kind="" iters=61000 extra=() settings t0 t1 rc site f
    src=$(src_dir "$1") || exit 2; data=$2; out=$3; shift 3
    while [ $# -gt 0 ]; do
        case $1 in
            --shiny) kind=shiny;;
            --nerf-synthetic) kind=nerf-synthetic;;
            --iterations) [ $# -ge 2 ] && [[ $2 =~ ^[1-9][0-9]*$ ]] || die "--iterations needs a positive integer"
                          iters=$2; shift;;
            --) shift; extra=("$@"); break;;
            *) die "train: unknown argument '$1' (--shiny, --nerf-synthetic, --iterations N, -- ARGS)";;
        esac
        shift
    done
    [ -n "$kind" ] || die "train: give the settings: --shiny (physically based scenes) or --nerf-synthetic (lego)"
    [ -d "$data" ] || die "$data: no such folder"
    for f in transforms_train.json transforms_test.json; do
        [ -f "$data/$f" ] || die "$data/$f: not found (its --eval reads the test views from transforms_test.json)"
    done
    [ ! -e "$out/point_cloud" ] && [ ! -e "$out/timing.json" ] \
        || die "$out: already holds a training run (point_cloud/ or timing.json): give another OUT"
    need_built "$src"
    site=$(site_of "$src"); data=$(cd "$data" && pwd); out=$(abs_dir "$out")
    settings=(--eval --iterations "$iters" --white_background)
    [ "$kind" = nerf-synthetic ] && settings+=(--densification_interval_when_prop 100)
    echo "[train] $(basename "$out"): train.py -s $data ${settings[*]} ${extra[*]}"
    t0=$(date +%s.%N)
    (cd "$src" && PYTHONPATH=$(path_of "$site")${PYTHONPATH:+:$PYTHONPATH} \
        exec "$PY" -u train.py -s "$data" -m "$out" "${settings[@]}" "${extra[@]}") > "$out/train.log" 2>&1
    rc=$?
    t1=$(date +%s.%N)
    "$PY" "$HELPER" timing --log "$out/train.log" --start "$t0" --end "$t1" --iterations "$iters" --model "$out" \
        --src "$src" --data "$data" --kind "$kind" --settings "${settings[*]}${extra[*]:+ ${extra[*]}}" --rc $rc \
        --out "$out/timing.json" || rc=1
    if [ $rc != 0 ]; then
        tr '\r' '\n' < "$out/train.log" | tail -15
        fail "train.py failed (status $rc; log $out/train.log)"
    fi
}

cmd_render() {
    [ $# -ge 2 ] || usage
    local src out site args=()
    src=$(src_dir "$1") || exit 2; out=$2; shift 2
    while [ $# -gt 0 ]; do
        case $1 in
            --iteration) [ $# -ge 2 ] && [[ $2 =~ ^([0-9]+|all|latest)$ ]] || die "--iteration needs N, all or latest"
                         args+=(--iteration "$2"); shift;;
            --data) [ $# -ge 2 ] && [ -d "$2" ] || die "--data needs a dataset folder"; args+=(--data "$2"); shift;;
            --views) [ $# -ge 2 ] && [[ $2 =~ ^[1-9][0-9]*$ ]] || die "--views needs a count of at least 1"
                     args+=(--views "$2"); shift;;
            *) die "render: unknown argument '$1' (--iteration N|all|latest, --data DIR, --views N)";;
        esac
        shift
    done
    [ -d "$out" ] || die "$out: no such folder"
    need_built "$src"
    site=$(site_of "$src")
    (cd "$src" && PYTHONPATH=$(path_of "$site")${PYTHONPATH:+:$PYTHONPATH} \
        "$PY" "$HELPER" render "$src" "$out" "${args[@]}")
}

[ $# -ge 1 ] || usage
cmd=$1; shift
case $cmd in
    build) cmd_build "$@";;
    patch) cmd_patch "$@";;
    train) cmd_train "$@";;
    render) cmd_render "$@";;
    -h|--help|help) usage;;
    *) die "unknown command '$cmd' (build, patch, train, render)";;
esac
