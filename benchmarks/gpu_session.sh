#!/usr/bin/env bash
# The GPU session: CUDA tests, throughput table, a full-scale study run.
# Run on the device machine after warp is installed (docs/gpu.md):
#   bash benchmarks/gpu_session.sh tests|bench|study|short|b1|all
# one: CUDA tests, bench 1M (both slot orders) + 100k (graphs off/on), full study prepare + 1 s run (< 10 min)
# micro: a 2-minute subset (graph and neighbour tests on CUDA, 1M and 100k bench)
# mini: a 4-minute subset (some CUDA tests, 1M bench, full-scale bed with short settle + 0.1 s run)
# b1: bench 100k + 1M, CUDA tests, quickstart on cuda:0 (one call, < 9 min)
# check: CUDA tests (broadphase + graphs first), 1M bench graphs off/on, quickstart on cuda:0 from the
#        carried CPU 0-moment state (carry "prepared"), < 8 min
# check2: CUDA tests of graphs and broadphase (cold compile included), quickstart without sensor on cuda:0,
#         memory per particle, the 1 M bench in both particle orders
# check3: the shortest useful call: graph and broadphase tests on CUDA, memory, the 1 M bench (~5 min)
# design: the study's single-factor design at full scale (13 runs, probes), packed by benchmarks/pack_runs.py
# repro: the reproduction experiments' variants at full scale (scripts/reproduction.py; docs/reproduction.md)
# stab: the full-scale bed's stability against its bond bound (scripts/stability_scan.py)
# sensor: the level-0 condition with a free sensor (sensor.motion = free) at 250, 100, 400 mm
# variants: the level-0 condition, probes only, with bonds at 1.05 R, at 1.00 R (formed on the first's relaxed
#           bed: factory.relaxed_donor) and with the contacts off while bonded (its own bonded relaxation)
# sens: sensitivity of the level-0 condition (dt 2.0e-5, probe radius 25 mm, two more bed seeds)
# calibrated: the design with the calibrated option (docs/reproduction.md) into runs/study_calibrated
# calibrated_seed: the same on another bed (SEED=2|3; prepare.seed) into runs/study_calibrated_seed$SEED (~7 min)
# profile: per-kernel times of the 1M bench (benchmarks/profile_step.py)
# ab: the 1 M bench (and the study run's profile) of the code before a change (.device/base) against the tree
# runprofile: a full-scale run's time by phase and by kernel (benchmarks/profile_run.py) beside the 1M bench's
# bounds: the 1 M bench with the force kernel at the compiler's 158 registers and under __launch_bounds__(256, 2 | 3)
#         (128 / 80 registers, spilling; DEM_WARP_FORCE_BLOCKS; benchmarks/kernel_resources.py) -- ~4 min cold
# plates: the 1 M bench with a plate's contacts by its plane and by the BVH query (DEM_WARP_CUDA_PLATES=1 / 0), twice
# abbed: `ab` on the study's settled bed (bench_order.py, cells), prepared on the card if absent
# order: the full-scale study bed's step in fill order against the Morton numbering (benchmarks/bench_order.py;
#        needs the settled stage, which `design` leaves in prepared/)
# Next session (docs/gpu.md): runprofile, ab and the skin done 2026-12-24 (BENCHMARKS.md, 'GPU, fourth session')
set -uo pipefail
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
filt() { grep -v "^Warp\|^Module\|CUDA Toolkit\|Devices:\|\"cpu\"\|\"cuda:0\"\|Kernel cache\|/root/.cache"; }
tests() {
  timeout "${1:-300}" python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_laws.py tests/test_impact.py \
    tests/test_walls_rolling.py tests/test_neighbors_validation.py tests/test_bonds.py tests/test_scene.py tests/test_graph.py tests/test_numbering.py 2>&1 \
    | tee "$OUT/tests_cuda.log" | tail -15
}
bench() {
  timeout "${2:-300}" python3 benchmarks/bench_bed.py --device cuda:0 --n ${1:-100000 1000000 2000000} --steps 300 --repeat 3 \
    --warmup 30 ${GRAPH:-} 2>&1 | filt | tee "$OUT/bench_gpu.txt"
}
study() {  # $1: extra --set overrides for a shorter run
  ( time python3 -m dem_warp.cli prepare scenes/study.toml --device cuda:0 --no-progress $1 ) 2>&1 | filt | tee "$OUT/study_prepare.log"
  ( time python3 -m dem_warp.cli run scenes/study.toml --device cuda:0 --no-progress --out "$OUT/study_run.nc" $1 ) 2>&1 \
    | filt | tee "$OUT/study_run.log"
}
quick() {
  ( time timeout "${1:-120}" python3 -m dem_warp.cli run scenes/quickstart.toml --device cuda:0 --no-progress \
    --out "$OUT/quick_cuda.nc" ) 2>&1 | filt | tee "$OUT/quick_cuda.log" | tail -5
}
pack() {  # $1: folder of run files, $2: name, $3: run kept whole -- slim tar, xz, split in 15 MB parts into $OUT
  local t; t=$(mktemp -d)
  python3 benchmarks/pack_runs.py "$1"/*.nc --out "$t" --tar "$2_slim.tar" ${3:+--keep $3} 2>&1 | tail -1
  (cd "$t" && tar -cf - . | xz -T0 -6 | split -b 15M -d - "$OUT/$2.tar.xz.")
  ls -la "$OUT" | tail -n +2
}
SHORT="--set prepare.settle_time=0.3 --set time.duration=0.2 --set output.snapshot_cycle=1 --set output.snapshot_phases=[0.0,0.25]"
case "${1:-all}" in
  tests) tests ;;
  bench) bench ;;
  study) study "" ;;
  short) study "$SHORT" ;;
  one) tests 60
       B="python3 benchmarks/bench_bed.py --device cuda:0 --steps 300 --repeat 3 --warmup 30"
       ( timeout 80 $B --n 1000000 --layout both; timeout 35 $B --n 100000 --graph both ) 2>&1 | filt | tee "$OUT/bench_gpu.txt"
       timeout 210 bash -c "$(declare -f study filt); OUT=$OUT study ''" ;;
  micro) timeout 35 python3 -m pytest -q -x -p no:cacheprovider -k cuda tests/test_graph.py tests/test_neighbors_validation.py \
         2>&1 | tee "$OUT/tests_cuda.log" | tail -4
       ( timeout 55 python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 --steps 200 --repeat 2 --warmup 20;
         timeout 25 python3 benchmarks/bench_bed.py --device cuda:0 --n 100000 --steps 200 --repeat 2 --warmup 20 --graph both ) 2>&1 \
         | filt | tee "$OUT/bench_gpu.txt" ;;
  mini) timeout 50 python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_graph.py tests/test_neighbors_validation.py \
         tests/test_impact.py tests/test_bonds.py 2>&1 | tee "$OUT/tests_cuda.log" | tail -6
       timeout 60 python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 --steps 200 --repeat 2 --warmup 20 2>&1 \
         | filt | tee "$OUT/bench_gpu.txt"
       timeout 110 bash -c "$(declare -f study filt); OUT=$OUT study '--set prepare.settle_time=0.3 --set time.duration=0.1 --set output.snapshot_cycle=-1 --set time.checkpoint_interval=1.0'" ;;
  b1) GRAPH="--graph both" bench "100000 1000000" 250; tests 180; quick 80 ;;
  check)
       timeout 45 python3 -m pytest -q -x -p no:cacheprovider -k cuda tests/test_broadphase.py tests/test_graph.py 2>&1 \
         | tee "$OUT/tests_graph_cuda.log" | tail -4
       B="python3 benchmarks/bench_bed.py --device cuda:0 --steps 300 --repeat 3 --warmup 30"
       ( timeout 110 $B --n 1000000 --graph both; timeout 40 $B --n 100000 --graph both ) 2>&1 | filt | tee "$OUT/bench_gpu.txt"
       quick 70
       timeout 200 python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_neighbors_validation.py tests/test_laws.py \
         tests/test_impact.py tests/test_walls_rolling.py tests/test_bonds.py tests/test_scene.py 2>&1 \
         | tee "$OUT/tests_cuda.log" | tail -6 ;;
  check2)  # the CUDA graph tests with room for the cold compile; the quickstart without the sensor
       timeout "${T_TESTS:-150}" python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_broadphase.py tests/test_graph.py 2>&1 \
         | tee "$OUT/tests_graph_cuda.log" | tail -4
       ( time timeout 60 python3 -m dem_warp.cli run scenes/quickstart.toml --device cuda:0 --no-progress \
           --set sensor.enabled=false --out "$OUT/quick_cuda_nosensor.nc" ) 2>&1 | filt | tee "$OUT/quick_cuda_nosensor.log" | tail -3
       timeout 60 python3 benchmarks/memory.py --device cuda:0 --n 1000000 2>&1 | filt | tee "$OUT/memory_gpu.txt"
       timeout 90 python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 --steps 300 --repeat 3 --warmup 30 \
         --order both 2>&1 | filt | tee "$OUT/bench_gpu.txt" ;;
  check3)  # the shortest useful call (~5 min): graph and broadphase tests on CUDA, memory, the 1 M bench
       timeout "${T_TESTS:-150}" python3 -m pytest -q -p no:cacheprovider -k cuda tests/test_broadphase.py tests/test_graph.py 2>&1 \
         | tee "$OUT/tests_graph_cuda.log" | tail -4
       timeout 40 python3 benchmarks/memory.py --device cuda:0 --n 1000000 2>&1 | filt | tee "$OUT/memory_gpu.txt"
       timeout 80 python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 --steps 300 --repeat 3 --warmup 30 2>&1 \
         | filt | tee "$OUT/bench_gpu.txt" ;;
  design)  # $DESIGN_SET: overrides (e.g. the dt); $DESIGN_T: time cap [s]
       ( time timeout "${DESIGN_T:-480}" python3 -m dem_warp.cli sweep scenes/study.toml --device cuda:0 --no-progress \
           --resume ${DESIGN_SET:-} ) 2>&1 | filt | tee "$OUT/design.log" | tail -40
       D=${DESIGN_DIR:-runs/study}; ls -la "$D" prepared | tee -a "$OUT/design.log"
       # run files without snapshots in one tar, the level-0 run whole, xz'd and split under the 16 MB a file
       pack "$D" design A10mm_f11Hz_H300mm ;;
  calibrated)  # the design with the model docs/reproduction.md calibrated (its own runs/study_calibrated)
       DESIGN_SET="--set-file scenes/options/study-calibrated.toml" DESIGN_DIR=runs/study_calibrated OUT=$OUT \
         bash "$0" design ;;
  calibrated_seed)  # the calibrated design on another bed ($SEED: prepare.seed, default 2) into runs/study_calibrated_seed$SEED
       SEED=${SEED:-2}
       DESIGN_SET="--set-file scenes/options/study-calibrated.toml --set prepare.seed=$SEED --set output.dir=runs/study_calibrated_seed$SEED" \
         DESIGN_DIR=runs/study_calibrated_seed$SEED OUT=$OUT bash "$0" design ;;
  sens)  # the sensitivity runs of the level-0 condition (docs/results.md), each its own file; $SENS_T: time cap [s]
       R="python3 -m dem_warp.cli run scenes/study.toml --device cuda:0 --no-progress --set output.snapshot_cycle=-1"
       ( time timeout "${SENS_T:-480}" bash -c "mkdir -p runs/sens
           $R --set time.dt=2.0e-5 --out runs/sens/level0_dt2.0e-5.nc --resume
           $R --set probes.radius=0.025 --out runs/sens/level0_probe25mm.nc --resume
           $R --set prepare.seed=2 --out runs/sens/level0_seed2.nc --resume
           $R --set prepare.seed=3 --out runs/sens/level0_seed3.nc --resume" ) 2>&1 | filt | tee "$OUT/sens.log" | tail -40
       pack runs/sens sens ;;
  sensor)  # the level-0 condition with a free physical sensor at the bench distances (docs/stiffness.md); $SENSOR_T
       R="python3 -m dem_warp.cli run scenes/study.toml --device cuda:0 --no-progress --set output.snapshot_cycle=-1 --set sensor.motion=free"
       ( time timeout "${SENSOR_T:-480}" bash -c "mkdir -p runs/sensor
           $R --set sensor.distance=0.25 --out runs/sensor/free_L250mm.nc --resume
           $R --set sensor.distance=0.10 --out runs/sensor/free_L100mm.nc --resume
           $R --set sensor.distance=0.40 --out runs/sensor/free_L400mm.nc --resume" ) 2>&1 | filt | tee "$OUT/sensor.log" | tail -30
       python3 benchmarks/pack_runs.py runs/sensor/*.nc --out "$OUT" --tar sensor_slim.tar 2>&1 | tail -1 ;;
  variants)  # the level-0 condition, probes only: the study's bonds, 1.00 R, contacts off while bonded; $VAR_T
       R="python3 -m dem_warp.cli run scenes/study.toml --device cuda:0 --no-progress --set output.snapshot_cycle=-1 --set sensor.enabled=false"
       ( time timeout "${VAR_T:-300}" bash -c "mkdir -p runs/variants
           $R --out runs/variants/level0_probes.nc --resume
           $R --set soil.bonds.contact_radius_factor=1.0 --out runs/variants/level0_cr100.nc --resume
           $R --set soil.bonds.contact_while_bonded=false --out runs/variants/level0_contact_off.nc --resume" ) 2>&1 \
         | filt | tee "$OUT/variants.log" | tail -30
       python3 benchmarks/pack_runs.py runs/variants/*.nc --out "$OUT" --tar variants_slim.tar 2>&1 | tail -1 ;;
  repro)  # the reproduction experiments at full scale (docs/reproduction.md): the level-0 condition, probes only, 0.6 s,
          # under the variants scripts/reproduction.py names ($REPRO: which, most decisive first); $REPRO_T: time cap [s]
       ( time timeout "${REPRO_T:-480}" python3 scripts/reproduction.py run --scene scenes/study.toml --device cuda:0 \
           --set time.duration=0.6 --set output.snapshot_cycle=5 \
           --only ${REPRO:-base strength20k nobonds strength50k studydt strength10k fillbonds strength500k} ) 2>&1 \
         | filt | grep -v "steps/s" | tee "$OUT/repro.log" | tail -30
       pack runs/reproduction/soil-vibration-study repro ;;
  stab)  # where the full-scale bonded bed becomes unstable, against its bond bound (docs/scene.md)
       timeout "${STAB_T:-400}" python3 scripts/stability_scan.py scenes/study.toml --device cuda:0 \
         --factors 0.8 0.88 1.0 1.05 1.1 1.25 --steps 4000 2>&1 | filt | tee "$OUT/stab.txt" | tail -12 ;;
  ab)  # a change's speed on the card: the code before it (carried as .device/base/dem_warp, e.g. `git archive
       # BASE dem_warp | tar -x -C .device/base`) against the working tree, alternated, the 1 M bench bonded and
       # unbonded ($AB_ROUNDS rounds), then the study run's profile once each ($AB_RUN=1)
       for r in $(seq "${AB_ROUNDS:-2}"); do
         for side in base new; do
           pp=/tmp/site:$PWD; [ $side = base ] && pp=/tmp/site:$PWD/.device/base
           PYTHONPATH=$pp timeout 150 python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 --steps 300 --repeat 3 \
             --warmup 30 2>&1 | filt | grep "bonded" | sed "s/^/$side round $r  /" | tee -a "$OUT/ab_bench.txt"
         done
       done
       if [ -n "${AB_RUN:-}" ]; then
         for side in base new; do
           pp=/tmp/site:$PWD; [ $side = base ] && pp=/tmp/site:$PWD/.device/base
           PYTHONPATH=$pp timeout 200 python3 benchmarks/profile_run.py scenes/study.toml --device cuda:0 \
             --set time.duration=0.2 --set output.snapshot_cycle=1 --steps 100 2>&1 | grep "^# \|vibration\|relaxation" \
             | sed "s/^/$side  /" | tee -a "$OUT/ab_run.txt"
         done
       fi ;;
  fetchbed)  # the study's settled stage (0.5 M particles) prepared on the card; what bench_order.py reads of it
             # (x, radius: 16 MB) sent back as an xz'd npz in 15 MB parts: cat $OUT/bed.npz.xz.* | xz -dc > bed.npz
       timeout 200 python3 -m dem_warp.cli prepare scenes/study.toml --device cuda:0 --no-progress 2>&1 | filt | tail -3
       f=$(ls prepared/soil-vibration-study-depth300mm-settled-*.nc | head -1); echo "$f" > "$OUT/bed_name.txt"
       python3 -c "import sys, numpy as np; from dem_warp import checkpoint; a = checkpoint.load(sys.argv[1])[0]; \
np.savez('/tmp/bed.npz', x=a['x'], radius=a['radius']); print(len(a['x']), 'particles')" "$f"
       xz -T0 -6 -c /tmp/bed.npz | split -b 15M -d - "$OUT/bed.npz.xz."; ls -la "$OUT" ;;
  runprofile)  # where a full-scale run's time goes (benchmarks/profile_run.py): the study's level-0 run, 0.2 s of
               # vibration ($RP_SET), its 0-moment state prepared first; then the 1 M bench's kernels beside it
       timeout "${RP_T:-420}" python3 benchmarks/profile_run.py scenes/study.toml --device cuda:0 \
         ${RP_SET:---set time.duration=0.2 --set output.snapshot_cycle=1} --steps 100 2>&1 | filt | tee "$OUT/profile_run.txt"
       ( cd benchmarks && timeout 100 python3 profile_step.py --device cuda:0 --n 1000000 --bonds --steps 100 ) 2>&1 \
         | filt | tee "$OUT/profile.txt" ;;
  profile)  # per-kernel times beside the byte model (benchmarks/NOTES.md)
       ( cd benchmarks && timeout 120 python3 profile_step.py --device cuda:0 --n 1000000 --bonds --steps 100;
         timeout 60 python3 profile_step.py --device cuda:0 --n 1000000 --steps 100 ) 2>&1 | filt | tee "$OUT/profile.txt" ;;
  bounds)  # the force kernel's occupancy against its spills (benchmarks/NOTES.md)
       for b in 0 2 3; do
         DEM_WARP_FORCE_BLOCKS=$b timeout "${BOUNDS_T:-100}" python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 \
           --steps 300 --repeat 3 --warmup 30 2>&1 | filt | sed "s/^/blocks=$b  /" | tee -a "$OUT/bounds_gpu.txt"
       done ;;
  plates)  # a plate's contacts by its plane (the CPU's default) against the BVH query (CUDA's default):
           # 122-124 registers against 104-106 (benchmarks/kernel_resources.py); kernels.forces.ForceOptions.plates
       for p in 0 1 0 1; do
         DEM_WARP_CUDA_PLATES=$p timeout "${PLATES_T:-100}" python3 benchmarks/bench_bed.py --device cuda:0 --n 1000000 \
           --steps 300 --repeat 3 --warmup 30 2>&1 | filt | sed "s/^/plates=$p  /" | tee -a "$OUT/plates_gpu.txt"
       done ;;
  order)  # particle numbering on the full-scale bed (prepare.order; BENCHMARKS.md 'Particle numbering')
       timeout "${ORDER_T:-240}" python3 benchmarks/bench_order.py --device cuda:0 --scene scenes/study.toml \
         --bed "$(ls prepared/soil-vibration-study-depth300mm-settled-*.nc | head -1)" --steps 300 --warmup 30 \
         --orders file cells morton 2>&1 | filt | tee "$OUT/order_gpu.txt" ;;
  abbed)  # a change's speed on a settled bed (the touching-first rows change nothing on the lattice): the study's
          # settled stage prepared on the card if absent, then bench_order.py (cells, bonded as the scene) with the
          # code before (.device/base, as `ab`) and the tree, alternated, $AB_ROUNDS rounds
       ls prepared/soil-vibration-study-depth300mm-settled-*.nc >/dev/null 2>&1 || timeout 200 python3 -m dem_warp.cli \
         prepare scenes/study.toml --device cuda:0 --no-progress 2>&1 | filt | tail -2
       bed=$(ls prepared/soil-vibration-study-depth300mm-settled-*.nc | head -1)
       for r in $(seq "${AB_ROUNDS:-2}"); do
         for side in base new; do
           pp=/tmp/site:$PWD; [ $side = base ] && pp=/tmp/site:$PWD/.device/base
           PYTHONPATH=$pp timeout 200 python3 benchmarks/bench_order.py --device cuda:0 --scene scenes/study.toml \
             --bed "$bed" --steps 300 --warmup 30 --orders cells 2>&1 | filt | grep "cells" \
             | sed "s/^/$side round $r  /" | tee -a "$OUT/abbed.txt"
         done
       done ;;
  all) tests 150; bench "100000 1000000" 120; timeout 240 bash -c "$(declare -f study filt); OUT=$OUT study \"$SHORT\"" ;;
esac
