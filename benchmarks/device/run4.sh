# issue #2's training speed on one GPU, nothing else on the machine: the NAE / NAE-DF throughput rows and the
# time to the paper's Banana NAE Leading Time (0.25 s) on validation by the shipped two-stage recipe (200 epochs
# from scratch, then a 40-epoch fine-tune of the best). Needs the real data in the ignored .gpu/data/origin:
# carry [".gpu"] (no wheels needed).
source benchmarks/device/setup.sh
export PYTHONUNBUFFERED=1
set -x
date -u
timeout 540 python3 -m benchmarks.train_throughput --data .gpu/data/origin --object Banana \
  --json $OUT/train_time_to_lt_gpu.json --models nae nae_df --epochs 3 --time-to-lt 0.25 --max-epochs 200 \
  --fine-tune-epochs 40 > $OUT/train_time_to_lt_gpu.log 2>&1
date -u
tail -5 $OUT/*.log
