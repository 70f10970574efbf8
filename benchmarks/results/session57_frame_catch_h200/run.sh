# session 57: catches of the four files shipped in session 56 (in the throw's frame) against the files they
# replaced, the same worlds (seed 0), side by side on one GPU, deterministic ops, full-precision products
source benchmarks/device/setup.sh
export JAX_DEFAULT_MATMUL_PRECISION=highest
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_deterministic_ops=true"
mkdir -p $OUT/c
T=${T:-540}
lane() { o=$1; p=$2; ck=$3; tag=$4; n=$5
  timeout $T python3 -m sims.catch --object $o --predictor $p --checkpoint $ck --n $n --chunk 1024 \
    --json $OUT/c/catch_${o}_${p}_$tag.json > $OUT/c/${o}_${p}_$tag.log 2>&1; }
for pair in "banana nae Banana 2048" "bottle nae Bottle 1024" "gourd nae Gourd 1024" "gourd nae_df Gourd 1024"; do
  set -- $pair
  lane $1 $2 checkpoints/$2/$3.npz new $4 &
  lane $1 $2 .gpu/old/$2/$3.npz old $4 &
done
wait
tail -qn 1 $OUT/c/*.log | cut -c1-300
cd $OUT && tar czf catch57.tgz c && rm -rf c
