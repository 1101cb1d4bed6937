# Next call after stream_coarse.sh on the same warm machine: the fine stage on the new
# coarse features while the builders go on adding samples of the same seed, then
# calibration and the weights back in 15 MB parts. Seventh lease: TRAIN_SECONDS=330 gave
# 2,000 fine steps (weights/README.md, "Seventh lease").
#   SEED (as given to stream_coarse.sh, default 15000), TRAIN_SECONDS (default 330),
#   GEN_WORKERS (default 12), LR / DECAY (default 1e-4 halved every 800 steps)
set -eo pipefail
SEED=${SEED:-15000}
source scripts/lease/env.sh
TRAIN_SECONDS=${TRAIN_SECONDS:-330}
start_builders $((TRAIN_SECONDS - 10)) gen_fine.json
train_streamed fine --lr ${LR:-1e-4} --lr-decay-every ${DECAY:-800} --time-limit $TRAIN_SECONDS
wait $builders
cat $OUT/gen_fine.json
cp $HOME/stream/log_fine.csv $OUT/log_stream_fine.csv
OMP_NUM_THREADS=4 python3 scripts/train_recipe.py calibrate --data $D --run $HOME/stream --which fine \
  --max-samples 6 --device cuda | cut -c1-300
split -b 15M $HOME/stream/irhairnet_fine.pt $OUT/streamfine.part   # rejoin: cat streamfine.parta? > weights/irhairnet.pt
