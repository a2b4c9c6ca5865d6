#!/usr/bin/env bash
# The GPU session: CUDA tests, throughput table, one full-scale study run.
# Run on the device machine after warp is installed (see docs/gpu.md):
#   bash benchmarks/gpu_session.sh tests|bench|study
set -uo pipefail
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
case "${1:-all}" in
  tests)
    python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_laws.py tests/test_impact.py tests/test_walls_rolling.py \
      tests/test_neighbors_validation.py tests/test_bonds.py tests/test_scene.py 2>&1 | tee "$OUT/tests_cuda.log" | tail -15 ;;
  bench)
    python3 benchmarks/bench_bed.py --device cuda:0 --n 100000 1000000 2000000 --steps 300 --warmup 30 2>&1 \
      | grep -v "^Warp\|Module" | tee "$OUT/bench_gpu.txt" ;;
  study)
    # full scale: prepare the 0-moment state of the 300 mm depth, then one 1 s run (probes + sensor at 250 mm)
    ( time python3 -m dem_warp.cli prepare scenes/study.toml --device cuda:0 --no-progress ) 2>&1 | grep -v "^Warp\|Module" | tee "$OUT/study_prepare.log"
    ( time python3 -m dem_warp.cli run scenes/study.toml --device cuda:0 --no-progress --out "$OUT/study_run.nc" ) 2>&1 | grep -v "^Warp\|Module" | tee "$OUT/study_run.log" ;;
esac
