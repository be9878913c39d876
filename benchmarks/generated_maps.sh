#!/usr/bin/env bash
# Two trace banks on road networks generated with SUMO's netgenerate (not in the repository),
# for the generalisation experiment (benchmarks/generalisation.py):
#
#   OUT_DIR/spider.npz  netgenerate --spider: 8 arms x 6 rings 100 m apart, 1.2 km x 1.2 km
#   OUT_DIR/rand.npz    netgenerate --rand: 200 junctions 50-100 m apart, ~1.5 km x 1.0 km
#
# Both like the shipped banks: 4 seeds, 1 h at dt = 10 s after a 300 s warm-up (T = 360
# frames), M = 128 slots, ~100 vehicles (--vehicles 100 calibrates the insertion period).
# Junctions get actuated traffic lights, as in the built-in grid10: with priority junctions,
# spider and random networks of this size sat at the 128-vehicle cap in 10-44% of the frames
# at 100 vehicles (docs/traces.md, "Generated networks"). --strict: stop rather than
# write an unhealthy bank.
#
# usage: bash benchmarks/generated_maps.sh OUT_DIR      (~75 s for both on 2 cores)
set -euo pipefail
out=${1:?usage: bash benchmarks/generated_maps.sh OUT_DIR}
mkdir -p "$out"

netgenerate --spider --spider.arm-number 8 --spider.circle-number 6 --spider.space-radius 100 \
    --spider.omit-center --default-junction-type traffic_light --tls.default-type actuated \
    --seed 0 --no-warnings --output-file "$out/spider.net.xml"
netgenerate --rand --rand.iterations 200 --rand.min-distance 50 --rand.max-distance 100 \
    --default-junction-type traffic_light --tls.default-type actuated \
    --seed 0 --no-warnings --output-file "$out/rand.net.xml"

for name in spider rand; do
    jaxmec traces build --net "$out/$name.net.xml" --seeds 0 1 2 3 --vehicles 100 --strict \
        --no-progress -o "$out/$name.npz"
done
