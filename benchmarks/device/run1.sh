# timing benchmarks, one at a time (nothing else on the machine)
source benchmarks/device/setup.sh
set -x
date -u
timeout 160 python3 -m benchmarks.latency --device gpu --json $OUT/latency_gpu.json --batches 4096,1,64 --calls 300 --budget 4 --warmup 20 > $OUT/latency.log 2>&1
date -u
timeout 150 python3 -m benchmarks.sim_throughput --json $OUT/sim_throughput_gpu.json --reps 1 --ns 1024,4096,16384 --cpu-mjx-max-n 1 > $OUT/sim_throughput.log 2>&1
date -u
timeout 120 python3 -m benchmarks.scaling --json $OUT/scaling_gpu.json --reps 2 > $OUT/scaling.log 2>&1
date -u
tail -5 $OUT/*.log
