#!/usr/bin/env bash
# Stage one (or more) pieces of the split Warp wheel on the GPU machine.
#
# The device tool carries at most 64 MiB per call, so the 149 MB warp-lang wheel
# travels as four 37.3 MB pieces (.whl/warp.part00 .. 03, built by make_stage.sh; git-ignored via
# .git/info/exclude), one per call, each named in that call's `carry`:
#
#   run(command="bash benchmarks/gpu/stage_part.sh 0", carry=[".whl/warp.part00"])
#   run(command="bash benchmarks/gpu/stage_part.sh 1", carry=[".whl/warp.part01"])
#   run(command="bash benchmarks/gpu/stage_part.sh 2", carry=[".whl/warp.part02"])
#   run(command="bash benchmarks/gpu/stage_part.sh 3 && bash benchmarks/gpu/measure.sh",
#       carry=[".whl/warp.part03", ".whl/gsplat-1.5.3-py3-none-any.whl"])
#
# The pieces land in /root/wp/, which survives only while the machine stays warm
# (about 30 s after a call), so make the calls back to back.
# Any gsplat wheel found in .whl/ is copied to /root/wp/ as well.
set -u
cd "$(dirname "$0")/../.."
DEST=${WP_DIR:-/root/wp}
mkdir -p "$DEST"
[ $# -ge 1 ] || { echo "usage: $0 N [N...]   (N = 0 .. 3 or 00 .. 03; 'scene' stages only .whl/scene_* dirs)"; exit 2; }
rc=0
for n in "$@"; do
    [ "$n" = scene ] && continue
    p=$(printf 'warp.part%02d' "$((10#$n))")
    if [ -f ".whl/$p" ]; then
        cp -f ".whl/$p" "$DEST/$p.tmp" && mv -f "$DEST/$p.tmp" "$DEST/$p" \
            && echo "staged $p ($(stat -c %s "$DEST/$p") bytes)" || rc=1
    else
        echo "ERROR: .whl/$p not in the working tree (name it in carry)"; rc=1
    fi
done
for d in .whl/scene_*; do  # a pre-generated built-in scene (measure.sh uses /root/wp/scene_<size>_<views>)
    [ -d "$d" ] && rm -rf "$DEST/$(basename "$d")" && cp -r "$d" "$DEST/" && echo "staged scene $(basename "$d")"
done
for w in .whl/gsplat-*.whl; do
    [ -f "$w" ] && cp -f "$w" "$DEST/" && echo "staged $(basename "$w")"
done
echo "now in $DEST:"; ls -l "$DEST"
exit $rc
