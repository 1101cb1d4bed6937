# One call (about 9.5 minutes): held-out set, fresh training data, then the coarse stage
# continued from the shipped weights with the samples held in memory.
#   GEN_SECONDS (default 150), TRAIN_SECONDS (default 330), SEED (dataset seed, default
#   6000: 1000, 2000 and 3000 trained the shipped weights, 9000 is the held-out set)
set -eo pipefail
SEED=${SEED:-6000}
source scripts/lease/env.sh
build_held_data
build_train_data ${GEN_SECONDS:-150}
python3 scripts/train_recipe.py coarse --data $D --run $R --config full --batch 4 --points 16384 \
  --lr ${LR:-1e-4} --lr-decay-every ${DECAY:-2000} --time-limit ${TRAIN_SECONDS:-330} --chunk 1000 \
  --workers 14 --preload --device cuda --init weights/irhairnet.pt 2>&1 | grep '"stage"' | cut -c1-400
cp $R/log_coarse.csv $OUT/
split -b 15M $R/irhairnet_coarse.pt $OUT/coarse.part   # rejoin here: cat coarse.parta? > irhairnet_coarse.pt
