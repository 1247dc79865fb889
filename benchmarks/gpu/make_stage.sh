#!/usr/bin/env bash
# Build the git-ignored .whl/ that the GPU calls carry (docs/peers.md "GPU plan"), on the development machine
# (it needs the network; the GPU machine has none). Each file is made only when missing, so the script is cheap
# to run again; a failed step leaves no half-written file behind.
#
#   bash benchmarks/gpu/make_stage.sh [--dr-src DIR] [--lego-src DIR] [--envmaps DIR] [--lego DIR]
#
#   warp.part00..03      the warp-lang 1.19.0 wheel in four 37.3 MB pieces (setup.sh joins them and checks its sha256)
#   mi.part00..03        Mitsuba 3.9.1, drjit 1.5.0 and OpenEXR 3.5.5 wheels for Python 3.12, one tar in four pieces
#                        (pbr.sh renders the 512 px set with them)
#   openexr-*.whl, plyfile-*.whl, gsplat-1.5.3-*.whl   wheels the GPU image lacks
#   3dgs-dr.tar.gz       the authors' code at e285f6b from DIR (a clone or the bare git directory `fetch` gives),
#                        without its .git and assets (about 1 MB)
#   lego.tar             NeRF-synthetic lego as warpgs reads it (from --lego, default /work/data/lego; made there
#                        first by benchmarks/scenes/public_scenes.py when --lego-src names a beta-splatting copy)
#   envmaps/             the CC0 env maps of the set (benchmarks/scenes/fetch_envmaps.py into --envmaps)
# dr_site.tgz (the authors' compiled extensions) is not made here: the first period's `peers.sh finish` returns it.
set -eu
cd "$(dirname "$0")/../.."
DR_SRC="" LEGO_SRC="" ENVMAPS=/work/data/envmaps LEGO=/work/data/lego
while [ $# -gt 0 ]; do
    case $1 in
        --dr-src) DR_SRC=$2; shift 2;;
        --lego-src) LEGO_SRC=$2; shift 2;;
        --envmaps) ENVMAPS=$2; shift 2;;
        --lego) LEGO=$2; shift 2;;
        *) echo "make_stage.sh: error: unknown option $1" >&2; exit 2;;
    esac
done
DR_COMMIT=e285f6b
W=.whl
mkdir -p "$W"
TMP=$(mktemp -d); trap 'rm -rf "$TMP"' EXIT
say() { echo "[make_stage] $*"; }
download() {  # SPEC...: cp312 manylinux wheels into $TMP/dl
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 -d "$TMP/dl" "$@"
}

if [ ! -f "$W/warp.part03" ]; then
    download warp-lang==1.19.0
    whl=$(ls "$TMP"/dl/warp_lang-1.19.0-*.whl)
    grep -q "c797f5f4aa9925f676e20dd28e5416fee794499f3f3c0a5b66f2d4dfc2de9e32" <(sha256sum "$whl") \
        || { echo "make_stage.sh: error: $whl: not the sha256 setup.sh checks" >&2; exit 1; }
    split -b 37319369 -d -a 2 "$whl" "$TMP/warp.part" && mv -f "$TMP"/warp.part0? "$W/"
    say "warp.part00-03"
fi
if [ ! -f "$W/mi.part03" ]; then
    rm -rf "$TMP/dl"; download mitsuba==3.9.1 drjit==1.5.0 openexr==3.5.5
    tar cf "$TMP/mi.tar" -C "$TMP/dl" . && split -n 4 -d -a 2 "$TMP/mi.tar" "$TMP/mi.part" && mv -f "$TMP"/mi.part0? "$W/"
    say "mi.part00-03"
fi
for spec in openexr==3.5.5 plyfile==1.1.5 gsplat==1.5.3; do
    name=${spec%%==*}; ver=${spec##*==}
    ls "$W/$name-$ver-"*.whl >/dev/null 2>&1 && continue
    rm -rf "$TMP/dl"; download "$spec" && mv -f "$TMP"/dl/*.whl "$W/" && say "$name $ver"
done
if [ ! -f "$W/3dgs-dr.tar.gz" ]; then
    if [ -z "$DR_SRC" ]; then
        say "skipped 3dgs-dr.tar.gz (--dr-src: a clone of github.com/gapszju/3DGS-DR or its bare git directory)"
    else
        gd=$DR_SRC; [ -d "$DR_SRC/.git" ] && gd=$DR_SRC/.git
        mkdir -p "$TMP/s/3DGS-DR"
        git --git-dir "$gd" archive "$DR_COMMIT" | tar x -C "$TMP/s/3DGS-DR"
        git --git-dir "$gd" rev-parse "$DR_COMMIT" > "$TMP/s/3DGS-DR/.commit"
        rm -rf "$TMP/s/3DGS-DR/assets" "$TMP"/s/3DGS-DR/submodules/*/third_party/glm/doc
        tar czf "$TMP/dr.tgz" -C "$TMP/s" 3DGS-DR && mv -f "$TMP/dr.tgz" "$W/3dgs-dr.tar.gz"
        say "3dgs-dr.tar.gz ($DR_COMMIT)"
    fi
fi
if [ ! -f "$W/lego.tar" ]; then
    if [ ! -f "$LEGO/transforms_train.json" ] && [ -n "$LEGO_SRC" ]; then
        python benchmarks/scenes/public_scenes.py lego --source "$LEGO_SRC" --out "$LEGO"
    fi
    if [ -f "$LEGO/transforms_train.json" ]; then
        tar cf "$TMP/lego.tar" -C "$(dirname "$LEGO")" "$(basename "$LEGO")" && mv -f "$TMP/lego.tar" "$W/lego.tar"
        say "lego.tar"
    else
        say "skipped lego.tar (--lego-src: a copy of github.com/RongLiu-Leo/beta-splatting)"
    fi
fi
if [ ! -d "$W/envmaps" ]; then
    python benchmarks/scenes/fetch_envmaps.py --cache "$ENVMAPS"
    mkdir -p "$TMP/envmaps" && cp "$ENVMAPS"/*.exr "$ENVMAPS"/license.txt "$TMP/envmaps/" && mv "$TMP/envmaps" "$W/envmaps"
    say "envmaps"
fi
ls -l "$W"
