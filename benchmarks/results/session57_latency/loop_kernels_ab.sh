# session 57: kernels per look-ahead step and p50 of NAE-DF at batch 4096, HEAD~ (A, R_t inside the loop) vs now
source benchmarks/device/setup.sh
rm -rf /tmp/old && mkdir -p /tmp/old && cp -r jaxnae benchmarks checkpoints /tmp/old/ && cp .gpu/nae_df_head.py /tmp/old/jaxnae/nae_df.py
for tag in old new old new; do
  dir=$PWD; [ $tag = old ] && dir=/tmp/old
  (cd $dir && PYTHONPATH=/tmp/site:$dir timeout 60 python3 -m benchmarks.loop_kernels --device gpu --models nae_df --batches 4096 --calls 100 --budget 1 --warmup 10 --json $OUT/k_$tag.json 2>&1 | grep "^| nae_df" | sed "s/^/$tag /")
done
