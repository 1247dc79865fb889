#!/usr/bin/env bash
# The physically based set on the GPU, in one device call after the staging calls (see stage_part.sh for the
# warp pieces; the same calls carry .whl/mi.partNN, the Mitsuba + drjit + OpenEXR wheels for Python 3.12, and
# .whl/data.partNN, a tar of the 256 px scenes rendered on the development machine):
#
#   STEPS="render decide quality" bash benchmarks/gpu/pbr.sh
#
#   render   the four 512 px scenes (make_pbr.py --scenes gpu --variant cuda_ad_rgb; PBR_SCENES=a,b: those
#            alone) and the built-in scenes at 512
#   decide   the reflection decision, `synthetic` preset, 1 seed, one run per scene at once, each stopped once
#            it has decided (reflection_decision.py confusion)
#   quality  complete `quick` runs of the 256 px scenes, auto / on / off, seed 0 (pbr_quality.py), JOBS at once
#
# Rows go to $OUT/rows/<benchmark>.jsonl (append them to benchmarks/results/ afterwards, as measure.sh says),
# the logs with them, packed into $OUT/pbr.tgz after every step.
set -u
T0=$(date +%s)
cd "$(dirname "$0")/../.."
FINAL=${OUT:-/tmp/out}; WORK=/tmp/pbr_out; rm -rf "$WORK"; mkdir -p "$WORK/rows" "$FINAL"
ROWS=$WORK/rows
STEPS=${STEPS:-render decide quality}
DEADLINE=${DEADLINE:-560}
JOBS=${JOBS:-8}
WP=/root/wp
say() { echo "== [$(( $(date +%s) - T0 )) s] $*"; }
left() { echo $(( DEADLINE - ($(date +%s) - T0) )); }
has() { case " $STEPS " in *" $1 "*) [ "$(left)" -gt 20 ]; return;; esac; return 1; }
pack() { tar czf "$FINAL/.pbr.tgz" -C "$WORK" . && mv -f "$FINAL/.pbr.tgz" "$FINAL/pbr.tgz"; }

bash benchmarks/gpu/setup.sh > "$WORK/setup.txt" 2>&1 || { tail -20 "$WORK/setup.txt"; exit 1; }
. $WP/env.sh
if [ ! -d $WP/mi/mitsuba ]; then  # Mitsuba, drjit and OpenEXR into a private target folder
    cat $WP/mi.part?? > $WP/mi.tar && mkdir -p $WP/mi_whl && tar xf $WP/mi.tar -C $WP/mi_whl \
        && pip install -q --no-deps --no-index --target $WP/mi $WP/mi_whl/*.whl >> "$WORK/setup.txt" 2>&1
fi
export PYTHONPATH=$WP/mi${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
if [ ! -d $WP/pbr256 ] && ls $WP/data.part?? >/dev/null 2>&1; then
    mkdir -p $WP/pbr256 && cat $WP/data.part?? | tar xf - -C $WP/pbr256
fi
say "setup: $(python -c 'import mitsuba, warp; print("mitsuba", mitsuba.__version__, "warp", warp.__version__)' 2>&1 | tail -1)"
nvidia-smi -L | tee "$WORK/gpu.txt"

if has render; then
    say "render the 512 px set (cuda_ad_rgb)"
    timeout "$(left)" python benchmarks/scenes/make_pbr.py --size 512 --scenes "${PBR_SCENES:-gpu}" --variant cuda_ad_rgb \
        --out $WP/pbr512 --envmap-cache .whl/envmaps --quiet > "$WORK/render512.txt" 2>&1
    tail -8 "$WORK/render512.txt"
    cp benchmarks/results/pbr_scenes.jsonl "$ROWS/" 2>/dev/null
    [ -n "${PBR_SCENES:-}" ] || python - <<'PY' > "$WORK/builtin512.txt" 2>&1
from warpgs.data_tools.synthetic import generate
for scene in ("reflective", "diffuse"):
    generate(f"/root/wp/builtin512/{scene}_512", scene=scene, width=512, height=512, n_train=100, n_test=25, seed=0)
PY
    say "scenes: $(ls $WP/pbr512 $WP/builtin512 2>/dev/null | tr '\n' ' ')"
fi
pack
if has decide; then
    say "decide: synthetic preset, 1 seed, every scene at once"
    for d in $WP/pbr512/* $WP/builtin512/*; do
        [ -f "$d/transforms_train.json" ] || continue
        timeout "$(left)" python benchmarks/reflection_decision.py confusion --data "$d" --seeds 0 --preset synthetic \
            --device cuda --results "$ROWS/reflection_decision.jsonl" > "$WORK/decide_$(basename "$d").txt" 2>&1 &
    done
    wait
    grep -h "seed 0:" "$WORK"/decide_*.txt
fi
pack
if has quality; then
    say "quality: quick preset, 256 px, auto / on / off, seed 0, $JOBS at once"
    ls -d $WP/pbr256/*/ | xargs -P "$JOBS" -I{} sh -c 'n=$(basename {}); timeout '"$(left)"' python benchmarks/pbr_quality.py \
        --data {} --modes auto,on,off --preset quick --seed 0 --device cuda --work /root/wp/q \
        --results '"$ROWS"'/pbr_quality.jsonl > '"$WORK"'/quality_$n.txt 2>&1'
    grep -h -A20 "^scene" "$WORK"/quality_*.txt | grep -v "^scene\|^--" | sort
fi
pack
say "done"
