#!/usr/bin/env bash
# The GPU side of docs/peers.md (issue #31): warpgs, plain 3DGS and the authors' code on the same scenes, on the
# offline GPU machine, in device calls of at most 10 minutes. Trainings run detached (setsid: their own process group),
# so they outlive the call that started them; `wait` follows them, `finish` renders, scores and packs.
#
#   bash benchmarks/gpu/peers.sh stage              copy what this call carries (.whl/warp.partNN, mi.partNN,
#                                                   plyfile-*.whl, openexr-*.whl, 3dgs-dr.tar.gz, dr_site.tgz,
#                                                   lego.tar, envmaps/) into /root/wp and unpack the authors'
#                                                   code and lego
#   bash benchmarks/gpu/peers.sh setup              warp + warpgs (setup.sh); needs the four warp pieces
#   bash benchmarks/gpu/peers.sh scenes [SCENE...]  the 512 px set (or the scenes named) on the GPU (pbr.sh
#                                                   render): /root/wp/pbr512; exit 3 while a scene is unfinished
#                                                   (run it again: it resumes)
#   bash benchmarks/gpu/peers.sh dr-build           the authors' code (dr_authors.sh build), detached
#   bash benchmarks/gpu/peers.sh dr-train SCENE...  its trainings, detached: lego with --nerf-synthetic and saves at
#                                                   every 3000th iteration (the curve), any other scene of pbr512
#                                                   with --shiny; SCENE_10k (lego_10k, shiny_ball_10k) its first
#                                                   10k iterations, for speed only (not scored)
#   bash benchmarks/gpu/peers.sh wg-warm [SCENE]    compile warpgs's CUDA kernels (a short run, lego by default)
#   bash benchmarks/gpu/peers.sh wg-train MODE SCENE...   warpgs trainings (MODE auto, on or off), detached; with
#                                                   WG_TAG=NAME WG_ARGS="--fresnel 0.1" a variant (runs wg_MODE-NAME_SCENE,
#                                                   scored as tool warpgs+NAME, warpgs-on+NAME or 3dgs+NAME)
#   bash benchmarks/gpu/peers.sh wg-val MODE SCENE...  the validation split, for choosing a variant: every 8th
#                                                   training view held out and scored (pbr_quality.py --split val,
#                                                   synthetic preset, seed 0): a detached job per scene trains
#                                                   MODE (once: later calls reuse it), and with
#                                                   VAL_VARIANT='NAME={"group": {...}}' another the variant
#                                                   beside it; rows in pbr_quality.jsonl
#   bash benchmarks/gpu/peers.sh wg-evidence SCENE...  the reflection decision's evidence at each settled point of
#                                                   discovery to the decision (reflection_decision.py evidence,
#                                                   synthetic preset, seed 0, to iteration 9001), one detached job
#                                                   per scene; WG_TAG=NAME WG_ARGS="--config FILE" for a variant;
#                                                   rows in reflection_decision.jsonl
#   bash benchmarks/gpu/peers.sh wg-stages SCENE...  warpgs's first 10k iterations with every stage timed
#                                                   (bench_train.py --stages; alone on the card, in the call)
#   bash benchmarks/gpu/peers.sh wg-speed SCENE...   warpgs default's first 10k iterations alone, in the call:
#                                                   with the authors' run of SCENE, finish's speed row for it
#   bash benchmarks/gpu/peers.sh wait [SECONDS]     until every detached job has finished (default 560 s;
#                                                   exit 3 while some still run)
#   bash benchmarks/gpu/peers.sh finish             render and score every finished run not scored yet (a warpgs
#                                                   run's error maps too: error_maps.py, $OUT/errors.tgz), and the
#                                                   speed rows (lego_10k against warpgs's lego auto run; each
#                                                   wg-speed run against the authors' run of its scene, or
#                                                   of its first 10k);
#                                                   rows and logs into $OUT/peers.tgz, the authors' build into
#                                                   $OUT/dr_site.tgz (carry it as .whl/dr_site.tgz next time)
#
# On a machine of several cards each detached training takes the least busy card (CUDA_VISIBLE_DEVICES, recorded
# in jobs/NAME/card; CARDS=N overrides nvidia-smi's count) and the timings made in the call take a free one.
# Several steps may follow each other in one call (`stage && setup && ...`). Rows: $OUT/peers.tgz holds
# rows/peer_scores.jsonl and rows/peer_speed.jsonl; append them to benchmarks/results/ afterwards.
set -u
cd "$(dirname "$0")/../.." || exit 1
WP=${WP_DIR:-/root/wp}
P=$WP/peers
SRC=$P/3DGS-DR
RUNS=$P/runs
JOBS=$P/jobs
ROWS=$P/rows
BIN=$P/bin  # a copy of benchmarks/peers for detached jobs: a later call lays the working tree anew
ENVS=". '$WP/env.sh'; export PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/root/.cache/warp"
COMMIT_ARG=${COMMIT:+--commit $COMMIT}  # the commit measured (git on the device does not name the tree it was sent)
DEVICE=${DEVICE:-cuda}  # (cpu only to try the steps out on a machine without a GPU)
DR_ARGS=${DR_ARGS:-}    # more dr_authors.sh train options, e.g. "--iterations 500" for a smoke test
WG_ARGS=${WG_ARGS:-}    # more warpgs train options, e.g. "--iterations 500"
WG_TAG=${WG_TAG:-}      # names a wg-train variant (with its WG_ARGS), e.g. WG_TAG=fresnel01 WG_ARGS="--fresnel 0.1"
VAL_VARIANT=${VAL_VARIANT:-}  # wg-val's variant, pbr_quality.py's NAME=JSON, e.g. shiny="$(cat benchmarks/gpu/shiny_line.json)"
VAL_ARGS=${VAL_ARGS:-}  # more pbr_quality.py options for wg-val, e.g. "--iterations 500"
SCENES512="shiny_ball metal_rough010 mirror_scene diffuse_textured"
CARDS=${CARDS:-$(nvidia-smi -L 2>/dev/null | grep -c '^GPU')}  # cards to spread trainings over (each on the least busy)
CURVE_VIEWS=13  # the lego curve's test views: warpgs's periodic evaluation takes the first 13 (lego_curve.json)
CURVE_SAVES="3000 6000 9000 12000 15000 18000 21000 24000 27000 30000 33000 36000 39000 42000 45000 48000 51000 54000 57000 60000"
mkdir -p "$WP" "$P" "$RUNS" "$JOBS" "$ROWS"
say() { echo "== [peers] $*"; }
die() { echo "warpgs: error: $*" >&2; exit 2; }
envs() { [ -f "$WP/env.sh" ] || die "warpgs is not set up here (setup)"; eval "$ENVS"; }
data_of() { case ${1%_10k} in lego) echo "$WP/lego";; *) echo "$WP/pbr512/${1%_10k}";; esac; }  # SCENE[_10k]
need_scene() { [ -f "$(data_of "$1")/transforms_train.json" ] || die "$(data_of "$1"): no such scene"; }
need_tag() { [[ $WG_TAG =~ ^[a-z0-9]*$ ]] || die "WG_TAG: lower-case letters and digits only, got '$WG_TAG'"; }
need_mode() { case $2 in auto|on|off) ;; *) die "$1: MODE is auto, on or off, got '$2'";; esac; }  # STEP MODE
job() {  # NAME COMMAND [CARD]: COMMAND detached (setsid), on CARD where given; log, pid, card, exit status in $JOBS/NAME
    local d=$JOBS/$1 pre=""
    [ ! -e "$d" ] || { say "job $1 exists: not started again"; return 0; }
    mkdir -p "$d"; printf '%s\n' "$2" > "$d/cmd"
    [ -z "${3:-}" ] || { pre="export CUDA_VISIBLE_DEVICES=$3; "; echo "$3" > "$d/card"; }
    setsid nohup bash -c "$pre$2; echo \$? > '$d/rc'" > "$d/log" 2>&1 < /dev/null &
    echo $! > "$d/pid"
    say "started $1 (pid $!${3:+, card $3})"
}
running_on() {  # CARD: how many detached trainings run on it
    local d n=0
    for d in "$JOBS"/*/; do
        [ -f "$d/card" ] && [ ! -f "$d/rc" ] && [ "$(cat "$d/card")" = "$1" ] && kill -0 "$(cat "$d/pid")" 2>/dev/null \
            && n=$((n + 1))
    done
    echo $n
}
least_busy() {  # the card with the fewest running trainings (the lowest of equals); nothing on a machine without one
    local c n best="" fewest=0
    for ((c = 0; c < CARDS; c++)); do
        n=$(running_on $c)
        if [ -z "$best" ] || [ "$n" -lt "$fewest" ]; then best=$c; fewest=$n; fi
    done
    echo "$best"
}
alone_card() {  # a card for a timing made in the call: a free one, else a warning (the time is then not a speed)
    local c; c=$(least_busy)
    [ -z "$c" ] || [ "$(running_on "$c")" = 0 ] || say "WARNING: every card runs a training: this timing is not alone"
    [ -z "$c" ] || export CUDA_VISIBLE_DEVICES=$c
}

cmd_stage() {
    local f
    for f in .whl/warp.part?? .whl/mi.part?? .whl/plyfile-*.whl .whl/openexr-*.whl .whl/3dgs-dr.tar.gz .whl/dr_site.tgz .whl/lego.tar; do
        [ -f "$f" ] && cp -f "$f" "$WP/.$(basename "$f")" && mv -f "$WP/.$(basename "$f")" "$WP/$(basename "$f")" \
            && say "staged $(basename "$f")"
    done
    [ -d .whl/envmaps ] && mkdir -p "$WP/envmaps" && cp -f .whl/envmaps/* "$WP/envmaps/" && say "staged envmaps"
    if [ -f "$WP/3dgs-dr.tar.gz" ] && [ ! -d "$SRC" ]; then tar xzf "$WP/3dgs-dr.tar.gz" -C "$P" && say "unpacked $SRC"; fi
    if [ -f "$WP/dr_site.tgz" ] && [ -d "$SRC" ] && [ ! -d "$SRC/.dr_site" ]; then
        tar xzf "$WP/dr_site.tgz" -C "$SRC" && say "unpacked the authors' build"
    fi
    if [ -f "$WP/lego.tar" ] && [ ! -d "$WP/lego" ]; then tar xf "$WP/lego.tar" -C "$WP" && say "unpacked lego"; fi
    rm -rf "$BIN" && cp -r benchmarks/peers "$BIN"
    ls "$WP"
}

cmd_setup() {
    bash benchmarks/gpu/setup.sh > "$P/setup.txt" 2>&1 || { tail -20 "$P/setup.txt"; exit 1; }
    envs; say "setup: $(python -c 'import warp, warpgs; print("warp", warp.__version__)' 2>&1 | tail -1)"
}

cmd_scenes() {
    [ -d .whl/envmaps ] || { mkdir -p .whl && cp -r "$WP/envmaps" .whl/; } || die "no env maps staged (.whl/envmaps)"
    local s missing="" want=${*:-$SCENES512}
    DEADLINE=${DEADLINE:-450} STEPS=render PBR_SCENES=$(echo $want | tr ' ' ,) bash benchmarks/gpu/pbr.sh || exit 1
    for s in $want; do [ -f "$WP/pbr512/$s/transforms_test.json" ] || missing="$missing $s"; done
    [ -z "$missing" ] || { say "not rendered yet:$missing (run scenes again: make_pbr.py resumes)"; exit 3; }
}

cmd_dr_build() {
    [ -d "$SRC" ] || die "$SRC: not staged (carry .whl/3dgs-dr.tar.gz and run stage)"
    job dr_build "WHEELS='$WP' bash '$BIN/dr_authors.sh' build '$SRC'"
}

cmd_dr_train() {
    local s args
    [ -f "$SRC/.dr_site/env.sh" ] || die "the authors' code is not built (dr-build, then wait)"
    for s in "$@"; do
        need_scene "$s"
        case $s in
            lego) args="--nerf-synthetic $DR_ARGS -- --save_iterations $CURVE_SAVES";;
            lego_10k) args="--nerf-synthetic --iterations 10000 $DR_ARGS";;
            *_10k) args="--shiny --iterations 10000 $DR_ARGS";;
            *) args="--shiny $DR_ARGS";;
        esac
        job "dr_$s" "bash '$BIN/dr_authors.sh' train '$SRC' '$(data_of "$s")' '$RUNS/dr_$s' $args" "$(least_busy)"
    done
}

cmd_wg_warm() {
    envs; alone_card
    rm -rf /tmp/wg_warm
    timeout 400 warpgs train "$(data_of "${1:-lego}")" --out /tmp/wg_warm --iterations 300 --device "$DEVICE" \
        --no-progress 2>&1 | tail -2
}

cmd_wg_train() {
    local mode=$1 s cfg="" name
    need_mode wg-train "$mode"
    need_tag
    [ -z "$WG_TAG" ] || [ -n "$WG_ARGS" ] || die "WG_TAG=$WG_TAG names a variant: give its options in WG_ARGS"
    shift
    printf '{"eval_views": %d, "schedule": {"eval_every": 3000}}\n' $CURVE_VIEWS > "$P/lego_curve.json"
    for s in "$@"; do
        need_scene "$s"
        cfg=""; [ "$s" = lego ] && cfg="--config '$P/lego_curve.json'"
        name=wg_${mode}${WG_TAG:+-$WG_TAG}_$s
        job "$name" "$ENVS; warpgs train '$(data_of "$s")' --out '$RUNS/$name' --device $DEVICE \
            --reflection $mode $cfg $WG_ARGS" "$(least_busy)"
        [ -z "$WG_TAG" ] || printf '%s\n' "$WG_ARGS" > "$JOBS/$name/args"
    done
}

cmd_wg_val() {
    local mode=$1 s base name vname=${VAL_VARIANT%%=*}
    need_mode wg-val "$mode"
    [ -z "$VAL_VARIANT" ] || [[ $VAL_VARIANT =~ ^[a-z0-9]+=\{.*\}$ ]] \
        || die "VAL_VARIANT: NAME={JSON} with NAME of lower-case letters and digits, got '$VAL_VARIANT'"
    [[ $VAL_VARIANT != *"'"* ]] || die "VAL_VARIANT: no single quotes, got '$VAL_VARIANT'"
    shift
    for s in "$@"; do
        need_scene "$s"
        base="$ENVS; python benchmarks/pbr_quality.py --data '$(data_of "$s")' --modes $mode --preset synthetic \
            --split val --seed 0 --device $DEVICE --results '$ROWS/pbr_quality.jsonl' $COMMIT_ARG $VAL_ARGS"
        # the baseline is one job per scene and mode, shared by every variant that a later wg-val starts
        job "val_${mode}_$s" "$base --work '$RUNS/val_${mode}_$s'" "$(least_busy)"
        [ -n "$VAL_VARIANT" ] || continue
        name=val_$mode-${vname}_$s
        job "$name" "$base --work '$RUNS/$name' --variant '$VAL_VARIANT' --variants-only" "$(least_busy)"
    done
}

cmd_wg_evidence() {
    local s name
    need_tag
    for s in "$@"; do
        need_scene "$s"
        name=ev${WG_TAG:+-$WG_TAG}_$s
        job "$name" "$ENVS; python benchmarks/reflection_decision.py evidence --data '$(data_of "$s")' \
            --preset synthetic --seed 0 --until 9001 --device $DEVICE --results '$ROWS/reflection_decision.jsonl' \
            $COMMIT_ARG $WG_ARGS" "$(least_busy)"
    done
}

wg_first_10k() {  # WORK_PREFIX TAIL_LINES BENCH_OPTIONS SCENE...: warpgs's first 10k iterations, in the call
    local prefix=$1 lines=$2 extra=($3) s; shift 3
    envs; alone_card
    for s in "$@"; do
        need_scene "$s"
        python benchmarks/bench_train.py --data "$(data_of "$s")" --device "$DEVICE" --stop-after 10000 "${extra[@]}" \
            --results "$ROWS/bench_train.jsonl" --work "$RUNS/${prefix}_$s" $COMMIT_ARG $WG_ARGS 2>&1 | tail -"$lines"
    done
}

last_iteration() {  # DIR: "iteration N" of the newest training row of a metrics.jsonl under DIR, or nothing
    local f; f=$(ls -t "$1"/*/metrics.jsonl 2>/dev/null | head -1)
    [ -n "$f" ] && grep '"event": "train"' "$f" | tail -1 | grep -o '"iteration": [0-9]*' | sed 's/"//g; s/:/ /'
}

cmd_wait() {
    local limit=${1:-560} t0 d n running failed=0 progress
    t0=$(date +%s)
    while :; do
        running=0
        for d in "$JOBS"/*/; do
            [ -d "$d" ] || continue
            [ -f "$d/rc" ] && continue
            if kill -0 "$(cat "$d/pid")" 2>/dev/null; then running=$((running + 1)); else echo died > "$d/rc"; fi
        done
        [ $running = 0 ] || [ $(( $(date +%s) - t0 )) -ge "$limit" ] && break
        sleep 5
    done
    for d in "$JOBS"/*/; do
        [ -d "$d" ] || continue
        n=$(basename "$d")
        [ "$(cat "$d/rc" 2>/dev/null || echo 0)" = 0 ] || failed=1
        progress=$(cat "$RUNS/$n/train.log" "$d/log" 2>/dev/null | tr '\r' '\n' | grep -o '[0-9]*/[0-9]* \[[^]]*\]' | tail -1)
        [ -n "$progress" ] || progress=$(last_iteration "$RUNS/$n")  # wg-val: no progress bar, its runs' metrics
        [ -n "$progress" ] || progress=$(tail -1 "$d/log" 2>/dev/null | cut -c1-100)
        printf '%-22s %-8s %s\n' "$n" "$(cat "$d/rc" 2>/dev/null || echo running)" "$progress"
    done
    [ $running = 0 ] || exit 3
    [ $failed = 0 ] || { say "a job failed: see its log ($JOBS/NAME/log)"; exit 1; }
}

shared_of() {  # JOB: the most training jobs that ran at once on its card while JOB ran (start: its cmd file, end: rc)
    python - "$JOBS" "$1" <<'PY'
import os, sys, time
jobs, me = sys.argv[1:3]
def span(n):
    rc = os.path.join(jobs, n, "rc")
    return os.path.getmtime(os.path.join(jobs, n, "cmd")), os.path.getmtime(rc) if os.path.exists(rc) else time.time()
def card(n):
    f = os.path.join(jobs, n, "card")
    return open(f).read().strip() if os.path.isfile(f) else None
spans = [span(n) for n in os.listdir(jobs) if n != "dr_build" and os.path.isfile(os.path.join(jobs, n, "cmd"))
         and card(n) == card(me)]
s0, e0 = span(me)
print(max(sum(s <= t < e for s, e in spans) for t in [s0] + [s for s, _ in spans if s0 <= s < e0]))
PY
}

score() {  # RUN DATA TOOL SETTINGS TIMING JOB [ARGS...]
    local run=$1 data=$2 tool=$3 settings=$4 timing=$5 shared=(); shift 5
    [ -f "$JOBS/$1/cmd" ] && shared=(--shared-card "$(shared_of "$1")"); shift
    python benchmarks/peers/score_renders.py --data "$data" --renders "$run" --tool "$tool" --settings "$settings" \
        --timing "$timing" --results "$ROWS/peer_scores.jsonl" "${shared[@]}" $COMMIT_ARG "$@" && touch "$run/.scored"
}

cmd_finish() {
    local r n s mode tag tool settings
    envs
    for r in "$RUNS"/dr_*/; do
        r=${r%/}; n=$(basename "$r"); s=${n#dr_}
        [ -f "$r/timing.json" ] && [ ! -f "$r/.scored" ] && [ "${s%_10k}" = "$s" ] || continue
        grep -q '"exit_status": 0' "$r/timing.json" || { say "$n failed: not scored"; continue; }
        settings="3DGS-DR $(head -c 7 "$SRC/.commit" 2>/dev/null): $(python -c "import json,sys; print(json.load(open(sys.argv[1]))['settings'])" "$r/timing.json")"
        bash "$BIN/dr_authors.sh" render "$SRC" "$r" --iteration latest \
            && score "$r" "$(data_of "$s")" 3dgs-dr "$settings" "$r/timing.json" "$n" || continue
        if [ "$s" = lego ]; then  # then the curve: every save on the views of warpgs's periodic evaluation
            bash "$BIN/dr_authors.sh" render "$SRC" "$r" --iteration all --views $CURVE_VIEWS \
                && python benchmarks/peers/score_renders.py --data "$(data_of "$s")" --renders "$r/test_first$CURVE_VIEWS" \
                    --iteration all --views $CURVE_VIEWS --tool 3dgs-dr --settings "$settings" \
                    --results "$ROWS/peer_scores.jsonl" $COMMIT_ARG
        fi
    done
    for r in "$RUNS"/wg_*/; do
        r=${r%/}; n=$(basename "$r"); mode=${n#wg_}; mode=${mode%%_*}; s=${n#wg_"${mode}"_}
        [ -f "$r/summary.json" ] || continue
        if [ ! -f "$r/.scored" ]; then
            tag=${mode#*-}; [ "$tag" = "$mode" ] && tag=""; mode=${mode%%-*}  # wg_MODE-TAG_SCENE: a variant
            case $mode in auto) tool=warpgs;; on) tool=warpgs-on;; off) tool=3dgs;; esac
            settings="warpgs synthetic preset, --reflection $mode"
            [ -z "$tag" ] || { tool=$tool+$tag; settings="$settings $(cat "$JOBS/$n/args" 2>/dev/null)"; }
            warpgs render --ckpt "$r" --split test --outputs final,normal --out "$r/test_renders" --device "$DEVICE" \
                && score "$r/test_renders" "$(data_of "$s")" "$tool" "$settings" "$r/summary.json" "$n" \
                && touch "$r/.scored" || continue
        fi
        [ ! -f "$r/.errors" ] || continue  # its own mark: a finish cut off after the score row tries these again
        python benchmarks/error_maps.py --ckpt "$r" --out "$r/errors" --images 1 --device "$DEVICE" \
            --results "$ROWS/error_maps.jsonl" $COMMIT_ARG > "$r/errors.txt" 2>&1 \
            && touch "$r/.errors" && head -1 "$r/errors.txt" || say "$n: no error maps ($r/errors.txt)"
    done
    if [ -f "$RUNS/dr_lego_10k/timing.json" ] && [ -f "$RUNS/wg_auto_lego/metrics.jsonl" ] && [ ! -f "$P/.speed" ]; then
        python benchmarks/peers/peer_table.py speed --authors "$RUNS/dr_lego_10k" --warpgs "$RUNS/wg_auto_lego" \
            --scene lego --results "$ROWS/peer_speed.jsonl" $COMMIT_ARG && touch "$P/.speed"
    fi
    for r in "$RUNS"/speed_*/; do  # wg-speed runs: against the authors' run of the same scene (or its first 10k)
        r=${r%/}; s=${r##*/speed_}; a=$RUNS/dr_$s
        [ -f "$a/timing.json" ] || a=$RUNS/dr_${s}_10k
        [ -f "$r/run/metrics.jsonl" ] && [ -f "$a/timing.json" ] && [ ! -f "$r/.speed" ] || continue
        python benchmarks/peers/peer_table.py speed --authors "$a" --warpgs "$r/run" --scene "$s" \
            --results "$ROWS/peer_speed.jsonl" $COMMIT_ARG && touch "$r/.speed"
    done
    [ -f "$ROWS/peer_scores.jsonl" ] && python benchmarks/peers/peer_table.py table --results "$ROWS/peer_scores.jsonl" \
        --speed-results "$ROWS/peer_speed.jsonl"
    local final=${OUT:-/tmp/out}; mkdir -p "$final"
    (cd "$P" && tar czf "$final/.peers.tgz" rows jobs runs/*/timing.json runs/*/train.log runs/*/summary.json \
        runs/*/metrics.jsonl runs/speed_*/run/metrics.jsonl runs/val_*/*/summary.json runs/val_*/*/metrics.jsonl runs/*/test/*/views.json runs/*/test_first*/*/views.json dr_build.txt setup.txt 2>/dev/null; \
        mv -f "$final/.peers.tgz" "$final/peers.tgz")
    (cd "$P" && ls runs/*/errors/*.png > /dev/null 2>&1 \
        && tar czf "$final/.errors.tgz" runs/*/errors/*.png && mv -f "$final/.errors.tgz" "$final/errors.tgz")
    if [ -d "$SRC/.dr_site" ] && [ ! -f "$WP/dr_site.tgz" ] && [ ! -f "$P/.dr_site_sent" ]; then  # once a machine
        tar czf "$final/dr_site.tgz" -C "$SRC" --exclude='build_*.log' .dr_site && touch "$P/.dr_site_sent"
    fi
    ls -l "$final"
}

[ $# -ge 1 ] || { { echo "usage:"; sed -n '5,/^#$/p' "$0" | sed 's/^#//'; } >&2; exit 2; }
step=$1; shift
case $step in
    stage) cmd_stage;;
    setup) cmd_setup;;
    scenes) cmd_scenes "$@";;
    dr-build) cmd_dr_build;;
    dr-train) [ $# -ge 1 ] || die "dr-train: name the scenes"; cmd_dr_train "$@";;
    wg-warm) cmd_wg_warm "$@";;
    wg-train) [ $# -ge 2 ] || die "wg-train: MODE SCENE..."; cmd_wg_train "$@";;
    wg-val) [ $# -ge 2 ] || die "wg-val: MODE SCENE..."; cmd_wg_val "$@";;
    wg-evidence) [ $# -ge 1 ] || die "wg-evidence: name the scenes"; cmd_wg_evidence "$@";;
    wg-stages) [ $# -ge 1 ] || die "wg-stages: name the scenes"; wg_first_10k stages 32 --stages "$@";;
    wg-speed) [ $# -ge 1 ] || die "wg-speed: name the scenes"; wg_first_10k speed 6 "" "$@";;
    wait) cmd_wait "$@";;
    finish) cmd_finish;;
    *) die "unknown step '$step' (stage, setup, scenes, dr-build, dr-train, wg-warm, wg-train, wg-val, wg-evidence, wg-stages, wg-speed, wait, finish)";;
esac
