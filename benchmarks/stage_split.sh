#!/usr/bin/env bash
# Split the warp staging (../shared/hooks/stage-warp.sh's .device/a and .device/b: one xz stream of ~80 MB in
# two halves, and the netCDF4/cftime wheels) into pieces of 25 MB, so that each device call's carry stays
# under the 64 MiB a call may take *with the tracked tree and any untracked file git does not ignore* (28 MB
# at the end of 2026-12-23; the script prints it and refuses when a piece would not fit):
#   .device/s0 .. .device/s2   25 MB of the stream each
#   .device/s3                 the stream's rest and the wheels
# Then four calls back to back (docs/gpu.md, 'On this project's lent machine'; the machine stays warm ~30 s
# between calls):
#   1-3  carry [".device/sK"]  mkdir -p /tmp/wp && cp .device/sK/w_* /tmp/wp/
#   4    carry [".device/s3"]  mkdir -p /tmp/site && cat /tmp/wp/w_* .device/s3/w_* | xz -dc | tar -x -C /tmp/site \
#          && python3 -m pip install -q --no-index --no-deps --target /tmp/site .device/s3/wheels/*.whl; \
#          export PYTHONPATH=/tmp/site:$PWD; ...
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
[ -f .device/a/warp.part00 ] && [ -f .device/b/warp.part01 ] || {
  echo "stage_split: no .device/a/warp.part00 or .device/b/warp.part01: run ../shared/hooks/stage-warp.sh first" >&2; exit 1; }
rm -rf .device/b1 .device/c .device/s0 .device/s1 .device/s2 .device/s3 && mkdir -p .device/s0 .device/s1 .device/s2 .device/s3
t=$(mktemp -d); trap 'rm -rf "$t"' EXIT
cat .device/a/warp.part00 .device/b/warp.part01 | split -b 25000000 -d -a 2 - "$t/w_"
n=$(ls "$t" | wc -l)
[ "$n" -eq 4 ] || { echo "stage_split: the stream makes $n pieces of 25 MB, not 4: change the calls in docs/gpu.md" >&2; exit 1; }
for k in 0 1 2 3; do mv "$t/w_0$k" ".device/s$k/"; done
cp -r .device/b/wheels .device/s3/
tree=$( (git ls-files -z; git ls-files -z --others --exclude-standard) | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1)
big=$(du -sb .device/s0 .device/s1 .device/s2 .device/s3 | cut -f1 | sort -n | tail -1)
du -sh .device/s0 .device/s1 .device/s2 .device/s3
echo "tree $((tree / 1000000)) MB; the largest piece with it $(((tree + big) / 1000000)) MB (limit 67 MB)"
[ $((tree + big)) -lt 67108864 ] || { echo "stage_split: too large for one call: split finer" >&2; exit 1; }
