#!/usr/bin/env bash
# Second GPU job: CUDA tests, training throughput on an 800x800 built-in scene, the deterministic-mode cost.
# Run after stage_part.sh 0/1/2 (see stage_part.sh); writes everything under $OUT.
set -u
cd "$(dirname "$0")/../.."
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
bash benchmarks/gpu/setup.sh > "$OUT/setup.txt" 2>&1 || { tail -20 "$OUT/setup.txt"; exit 1; }
. /root/wp/env.sh
pip install --no-deps --no-index .whl/openexr-*.whl >> "$OUT/setup.txt" 2>&1
export WARP_CACHE_PATH=/root/.cache/warp PYTHONUNBUFFERED=1
echo "== pytest -k cuda"; timeout 200 python -m pytest -q tests -k cuda -p no:cacheprovider > "$OUT/pytest.txt" 2>&1; tail -2 "$OUT/pytest.txt"
echo "== train 800x800"; timeout 220 python benchmarks/bench_train.py --device cuda --size 800 --views 24 --iterations 6100 --json "$OUT/bench_train_cuda.json" 2>&1 | grep -v Warning | tail -9
B="--device cuda --sizes 800x800 --gaussians 300000 --channels 0 --warmup 5 --iters 20 --no-memory --time-budget 10"
echo "== raster default"; timeout 60 python benchmarks/bench_raster.py $B --json "$OUT/raster_default.json" 2>&1 | tail -2
echo "== raster deterministic"; timeout 90 python benchmarks/bench_raster.py $B --deterministic --json "$OUT/raster_det.json" 2>&1 | tail -2
