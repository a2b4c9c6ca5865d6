#!/usr/bin/env bash
# Split the warp staging's second half (.device/b, ~49 MB) in two so that each device call's carry stays
# under the 64 MiB a call may take *with the tracked tree* (23 MB on 2026-12-23; the script prints it):
# .device/b1 (30 MB) and .device/c (the rest and the netCDF4/cftime wheels).  Run after ../shared/hooks/stage-warp.sh; then three calls back to
# back (docs/gpu.md, 'On this project's lent machine'):
#   1  carry [".device/a"]   mkdir -p /tmp/wp && cp .device/a/warp.part00 /tmp/wp/
#   2  carry [".device/b1"]  cp .device/b1/p01_00 /tmp/wp/
#   3  carry [".device/c"]   mkdir -p /tmp/site && cat /tmp/wp/warp.part00 /tmp/wp/p01_00 .device/c/p01_01 \
#        | xz -dc | tar -x -C /tmp/site && python3 -m pip install -q --no-index --no-deps --target /tmp/site \
#        .device/c/wheels/*.whl; export PYTHONPATH=/tmp/site:$PWD; ...
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
[ -f .device/b/warp.part01 ] || { echo "stage_split: no .device/b/warp.part01: run ../shared/hooks/stage-warp.sh first" >&2; exit 1; }
rm -rf .device/b1 .device/c && mkdir -p .device/b1 .device/c
split -b 30000000 -d .device/b/warp.part01 .device/b1/p01_
mv .device/b1/p01_01 .device/c/
cp -r .device/b/wheels .device/c/
du -sh .device/a .device/b1 .device/c
tracked=$(git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1)
echo "tracked tree $((tracked / 1000000)) MB; each call carries it beside its part (limit 67 MB)"
