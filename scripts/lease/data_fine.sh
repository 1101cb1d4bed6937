# One call on a fresh machine when the coarse stage is already done (its exported weights
# are weights/irhairnet.pt): fresh training data, the fine stage from those weights,
# calibrate, and the weights back in 15 MB parts. Evaluate on the CPU afterwards.
#   GEN_SECONDS (default 100), TRAIN_SECONDS (default 200), SEED (dataset seed, default 7000)
set -eo pipefail
SEED=${SEED:-7000}
source scripts/lease/env.sh
build_train_data ${GEN_SECONDS:-100}
python3 scripts/train_recipe.py fine --data $D --run $R --config full --batch 4 --points 16384 \
  --lr ${LR:-1e-4} --lr-decay-every ${DECAY:-800} --time-limit ${TRAIN_SECONDS:-200} --chunk 500 \
  --workers 14 --preload --device cuda --init weights/irhairnet.pt 2>&1 | grep '"stage"' | cut -c1-400
cp $R/log_fine.csv $OUT/
python3 scripts/train_recipe.py calibrate --data $D --run $R --which fine --max-samples 6 --device cuda | cut -c1-300
split -b 15M $R/irhairnet_fine.pt $OUT/irhairnet.part     # rejoin: cat irhairnet.parta? > weights/irhairnet.pt
