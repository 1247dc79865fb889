#!/usr/bin/env bash
# Install warp-lang 1.19.0, gsplat 1.5.3 and warpgs on the (offline) GPU machine.
#
#   bash benchmarks/gpu/setup.sh            # idempotent; safe to run on every call
#   source /root/wp/env.sh                  # afterwards, in the same shell as python
#
# Inputs (staged beforehand, see stage_part.sh):
#   /root/wp/warp.part00 .. warp.part03     pieces of the warp-lang wheel (or .whl/warp.part* in the tree)
#   .whl/gsplat-*.whl or /root/wp/gsplat-*.whl
#   .whl/openexr-*.whl or /root/wp/openexr-*.whl  (the image has no OpenEXR; warpgs writes EXR normal maps)
# What it does:
#   1. joins the pieces into /root/wp/warp_lang-1.19.0-py3-none-manylinux_2_28_x86_64.whl, checks sha256
#   2. pip install --no-deps --no-index that wheel (falls back to --target /root/wp/site + PYTHONPATH
#      when the interpreter's site-packages cannot be written)
#   3. pip install --no-deps --no-index the gsplat wheel and, when OpenEXR does not import, the OpenEXR wheel
#      (same fallback)
#   4. pip install --no-deps --no-build-isolation --no-index -e .  for warpgs; if that fails, builds a
#      symlink tree /root/wp/pkg/warpgs/{...,kernels->kernels/,cli->cli/,...} following pyproject's
#      [tool.setuptools.package-dir] and puts it on PYTHONPATH (with PYTHONSAFEPATH=1 so the unmapped
#      ./warpgs in the repo root does not shadow it)
#   5. prints nvidia-smi -L and the versions of python/torch/warp/gsplat/nvcc
# Writes /root/wp/env.sh (WARP_CACHE_PATH=/root/.cache/warp, plus any PYTHONPATH the fallbacks need).
# Exit status: 0 when warp and warpgs import; 1 otherwise (gsplat problems only warn).
# WP_DIR (default /root/wp) and PYTHON (default python) can be overridden; FORCE_TREE=1 skips the
# editable install and uses the symlink tree (to test the fallback).
set -u
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
WP=${WP_DIR:-/root/wp}
PY=${PYTHON:-python}
WHL_NAME=warp_lang-1.19.0-py3-none-manylinux_2_28_x86_64.whl
WARP_VERSION=1.19.0
WARP_SHA256=c797f5f4aa9925f676e20dd28e5416fee794499f3f3c0a5b66f2d4dfc2de9e32
WARP_SIZE=149277474
GSPLAT_VERSION=1.5.3
ENV_FILE=$WP/env.sh
export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1 PIP_BREAK_SYSTEM_PACKAGES=1
PIP="$PY -m pip install -q --no-deps --no-index --no-cache-dir"

mkdir -p "$WP" /root/.cache/warp
cd "$REPO" || exit 1
say() { echo "[setup] $*"; }

# ---------------------------------------------------------------- env.sh
write_env() {
    {
        echo "# written by benchmarks/gpu/setup.sh"
        echo "export WARP_CACHE_PATH=/root/.cache/warp"
        echo "export PYTHONUNBUFFERED=1"
        local pp=""
        [ -d "$WP/site" ] && pp="$WP/site"
        if [ -f "$WP/warpgs_mode" ] && [ "$(cat "$WP/warpgs_mode")" = tree ]; then
            pp="$WP/pkg${pp:+:$pp}"
            echo "export PYTHONSAFEPATH=1"
        fi
        [ -n "$pp" ] && echo "export PYTHONPATH=$pp\${PYTHONPATH:+:\$PYTHONPATH}"
    } > "$ENV_FILE"
}
write_env
# shellcheck disable=SC1090
. "$ENV_FILE"

# ---------------------------------------------------------------- 1. join the wheel
WHL=$WP/$WHL_NAME
sha_ok() { [ -f "$1" ] && [ "$(stat -c %s "$1")" = "$WARP_SIZE" ] \
           && [ "$(sha256sum "$1" | cut -d' ' -f1)" = "$WARP_SHA256" ]; }
warp_ok() { $PY -c "import warp, sys; sys.exit(warp.__version__ != '$WARP_VERSION')" >/dev/null 2>&1; }

if warp_ok; then
    say "warp $WARP_VERSION already importable; skipping join/install"
else
    if sha_ok "$WHL"; then
        say "wheel already joined: $WHL"
    else
        parts=$(ls "$WP"/warp.part?? 2>/dev/null | sort)
        [ -n "$parts" ] || parts=$(ls "$REPO"/.whl/warp.part?? 2>/dev/null | sort)
        if [ -z "$parts" ]; then
            say "ERROR: no warp.part?? in $WP or .whl/ (stage the four pieces first: stage_part.sh)"
        else
            say "joining: $(echo $parts | tr '\n' ' ')"
            # shellcheck disable=SC2086
            cat $parts > "$WHL.tmp" && mv -f "$WHL.tmp" "$WHL"
            if sha_ok "$WHL"; then say "sha256 ok ($WARP_SIZE bytes)"
            else say "ERROR: joined wheel is $(stat -c %s "$WHL") bytes / bad sha256 (missing a part?)"; fi
        fi
    fi
    # ------------------------------------------------------------ 2. install warp
    if sha_ok "$WHL"; then
        if $PIP "$WHL"; then say "installed warp into the interpreter's site-packages"
        else
            say "site-packages install failed; using --target $WP/site"
            mkdir -p "$WP/site" && $PIP --upgrade --target "$WP/site" "$WHL"
            write_env; . "$ENV_FILE"
        fi
    fi
fi
warp_ok && WARP_RC=0 || { WARP_RC=1; say "ERROR: warp $WARP_VERSION does not import"; }

# ---------------------------------------------------------------- 3. gsplat
install_wheel() {  # PATTERN WHY: the first wheel of .whl/ or $WP matching PATTERN (the --target fallback as above)
    local w
    w=$(ls "$REPO"/.whl/$1 "$WP"/$1 2>/dev/null | head -1)
    if [ -z "$w" ]; then
        say "WARNING: no $1 in .whl/ or $WP ($2)"
    elif $PIP "$w"; then
        say "installed $(basename "$w")"
    else
        mkdir -p "$WP/site" && $PIP --upgrade --target "$WP/site" "$w" && say "installed $(basename "$w") into $WP/site"
        write_env; . "$ENV_FILE"
    fi
}
gsplat_ok() { $PY -c "import gsplat, sys; sys.exit(gsplat.__version__ != '$GSPLAT_VERSION')" >/dev/null 2>&1; }
if gsplat_ok; then
    say "gsplat $GSPLAT_VERSION already importable"
else
    install_wheel "gsplat-$GSPLAT_VERSION-*.whl" "carry .whl/gsplat-1.5.3-py3-none-any.whl"
    gsplat_ok || say "WARNING: gsplat $GSPLAT_VERSION does not import (benchmarks will run without it)"
fi
# ---------------------------------------------------------------- 3b. OpenEXR (a warpgs dependency the image lacks)
if ! $PY -c "import OpenEXR" >/dev/null 2>&1; then
    install_wheel "openexr-*.whl" "OpenEXR does not import: warpgs render of normal maps fails"
fi
$PY - <<'PYEOF' || true
import importlib.util
missing = [m for m in ("rich", "packaging", "ninja", "jaxtyping", "numpy") if importlib.util.find_spec(m) is None]
if missing:
    print("[setup] WARNING: gsplat runtime deps missing:", ", ".join(missing))
PYEOF

# ---------------------------------------------------------------- 4. warpgs
# The list of packages/dirs comes from pyproject.toml ([tool.setuptools] packages / package-dir).
PKGS=$($PY - <<'PYEOF'
import tomllib
cfg = tomllib.load(open("pyproject.toml", "rb")).get("tool", {}).get("setuptools", {})
print(" ".join(cfg.get("packages", ["warpgs"])))
PYEOF
)
[ -n "$PKGS" ] || PKGS=warpgs
IMPORT_CHECK="import importlib, sys
import warpgs
bad = []
for p in '$PKGS'.split():
    try: importlib.import_module(p)
    except Exception as e: bad.append(f'{p}: {type(e).__name__}: {e}')
if bad: print('\n'.join(bad)); sys.exit(1)"
# must import from the repo root (cwd on sys.path, as for 'python -m pytest') and from elsewhere
warpgs_ok() {
    (cd "$REPO" && $PY -c "$IMPORT_CHECK") && (cd /tmp && $PY -c "$IMPORT_CHECK")
}

build_tree() {   # symlink tree honouring package-dir, e.g. warpgs/kernels -> $REPO/kernels
    $PY - "$REPO" "$WP/pkg" <<'PYEOF'
import os, shutil, sys, tomllib
repo, dest = sys.argv[1], sys.argv[2]
cfg = tomllib.load(open(os.path.join(repo, "pyproject.toml"), "rb")).get("tool", {}).get("setuptools", {})
pkgs = cfg.get("packages", ["warpgs"]); pdir = cfg.get("package-dir", {})
src = lambda p: os.path.join(repo, pdir.get(p, p.replace(".", "/")))
shutil.rmtree(dest, ignore_errors=True); os.makedirs(dest)
for p in sorted(pkgs, key=lambda s: s.count(".")):
    target = os.path.join(dest, *p.split("."))
    mapped_children = {q.split(".")[p.count(".") + 1] for q in pkgs if q.startswith(p + ".")}
    os.makedirs(target, exist_ok=True)
    for e in os.listdir(src(p)):
        if e == "__pycache__" or e in mapped_children:
            continue
        os.symlink(os.path.join(src(p), e), os.path.join(target, e))
    print(f"[setup] tree: {p} -> {src(p)}")
PYEOF
}

PKG_RC=1
if [ -f "$WP/warpgs_mode" ] && [ "$(cat "$WP/warpgs_mode")" = tree ]; then
    build_tree >/dev/null   # refresh (new files in the repo)
fi
if warpgs_ok >/dev/null 2>&1 && (cd /tmp && $PY -c "import warpgs,os,sys; sys.exit(not os.path.realpath(warpgs.__file__).startswith(os.path.realpath('$REPO')))"); then
    say "warpgs already importable from this checkout ($(cat "$WP/warpgs_mode" 2>/dev/null || echo editable))"
    PKG_RC=0
else
    rm -f "$WP/warpgs_mode"; write_env; . "$ENV_FILE"
    if [ "${FORCE_TREE:-0}" != 1 ] \
       && $PY -m pip install -q --no-deps --no-build-isolation --no-index -e "$REPO" && warpgs_ok; then
        echo editable > "$WP/warpgs_mode"; say "warpgs installed editable"; PKG_RC=0
    else
        say "editable install failed; falling back to a symlink tree on PYTHONPATH"
        $PY -m pip uninstall -q -y warpgs >/dev/null 2>&1 || true
        build_tree && echo tree > "$WP/warpgs_mode"
        write_env; . "$ENV_FILE"
        if ! (cd "$REPO" && $PY -c "$IMPORT_CHECK") >/dev/null 2>&1 || [ -f "$REPO/tests/__init__.py" ]; then
            # pytest's rootdir insertion (tests/__init__.py) puts the repo root first on sys.path:
            # give this throwaway device copy the mapped subpackages too (untracked symlinks)
            $PY - "$REPO" <<'PYEOF'
import os, sys, tomllib
repo = sys.argv[1]
cfg = tomllib.load(open(os.path.join(repo, "pyproject.toml"), "rb")).get("tool", {}).get("setuptools", {})
for p, d in cfg.get("package-dir", {}).items():
    if "." in p:
        link = os.path.join(repo, *p.split("."))
        if not os.path.exists(link):
            os.symlink(os.path.relpath(os.path.join(repo, d), os.path.dirname(link)), link)
            print(f"[setup] in-repo link {os.path.relpath(link, repo)} -> {d}")
PYEOF
        fi
        if warpgs_ok; then say "warpgs importable via the symlink tree"; PKG_RC=0
        else say "ERROR: warpgs does not import"; fi
    fi
fi
if (cd /tmp && $PY -c "import warpgs.torch" >/dev/null 2>&1); then say "warpgs.torch imports"
else say "WARNING: 'import warpgs.torch' fails:"; (cd /tmp && $PY -c "import warpgs.torch" 2>&1 | tail -3); fi

# ---------------------------------------------------------------- 5. report
echo "----------------------------------------------------------------"
nvidia-smi -L 2>/dev/null || echo "nvidia-smi: not available"
command -v nvcc >/dev/null && nvcc --version | tail -2 | head -1
$PY - <<'PYEOF'
import sys, platform
print("python", sys.version.split()[0], sys.executable)
try:
    import torch
    print("torch", torch.__version__, "cuda", torch.version.cuda, "available", torch.cuda.is_available(),
          torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")
except Exception as e:
    print("torch: FAILED", e)
try:
    import warp as wp
    wp.init()
    print("warp", wp.__version__, "cuda devices", wp.get_cuda_device_count(), "cache", wp.config.kernel_cache_dir)
except Exception as e:
    print("warp: FAILED", e)
try:
    import gsplat
    print("gsplat", gsplat.__version__, gsplat.__file__)
except Exception as e:
    print("gsplat: not importable", e)
try:
    import warpgs, os
    print("warpgs", getattr(warpgs, "__version__", "?"), os.path.dirname(warpgs.__file__))
except Exception as e:
    print("warpgs: FAILED", e)
PYEOF
echo "env: $(tr '\n' ';' < "$ENV_FILE")"
echo "----------------------------------------------------------------"
[ $WARP_RC = 0 ] && [ $PKG_RC = 0 ]
