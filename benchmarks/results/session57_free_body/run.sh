# session 57: banana catches with the gyroscopic correction (this tree) and without it (HEAD's sims/catch.py), side
# by side on one GPU: oracle, newton, nae, nae_df, n = 2048 each, seed 0, deterministic ops, full-precision products
source benchmarks/device/setup.sh
export JAX_DEFAULT_MATMUL_PRECISION=highest
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_deterministic_ops=true"
rm -rf /tmp/old && mkdir -p /tmp/old && cp -r jaxnae sims checkpoints /tmp/old/ && cp .gpu/catch_head.py /tmp/old/sims/catch.py
mkdir -p $OUT/c
T=${T:-520}
N=${N:-2048}
lane() { dir=$1; p=$2; tag=$3
  (cd $dir && PYTHONPATH=/tmp/site:$dir timeout $T python3 -m sims.catch --object banana --predictor $p --n $N --chunk 1024 \
    --json $OUT/c/catch_banana_${p}_$tag.json > $OUT/c/banana_${p}_$tag.log 2>&1); }
for p in oracle newton nae nae_df; do
  lane $PWD $p gyro &
  lane /tmp/old $p plain &
done
wait
tail -qn 1 $OUT/c/*.log | cut -c1-300
grep -h "non-finite" $OUT/c/*.log
cd $OUT && tar czf catch57c.tgz c && rm -rf c
