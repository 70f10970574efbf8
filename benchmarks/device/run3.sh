# sim-pretraining of NAE-DF on Banana (#7): checkpoints/sim_pretrain.sh with the real data carried in .gpu/data
# (an ignored copy of ../shared/data/nae_paper_dataset/origin) and the runs in .gpu/runs, carried back in the next
# call when one call does not finish (each stage resumes or is skipped). The simulated throws go to /tmp/sim.
source benchmarks/device/setup.sh
mkdir -p .gpu/runs
date -u
SIM_EPOCHS=${SIM_EPOCHS:-1} DF_FRACTION=${DF_FRACTION:-1} SIM_CHUNK=4096 timeout ${T:-560} \
  bash checkpoints/sim_pretrain.sh .gpu/data/origin /tmp/sim .gpu/runs Banana > $OUT/sim_pretrain.log 2>&1
date -u
cp -r .gpu/runs $OUT/runs
tail -20 $OUT/sim_pretrain.log; tail -qn 2 .gpu/runs/*.log | cut -c1-300
