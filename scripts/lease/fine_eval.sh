# Next call on the same warm machine: optionally more coarse steps (COARSE_SECONDS, default
# 0: resumes the run's coarse checkpoint), the fine stage on the new coarse part, calibrate,
# eval on the held-out set, and the weights back in 15 MB parts.  TRAIN_SECONDS (default 200),
# SEED (default 6000) as given to data_coarse.sh
set -eo pipefail
SEED=${SEED:-6000}   # the training data of data_coarse.sh (same SEED)
source scripts/lease/env.sh
if [ "${COARSE_SECONDS:-0}" != 0 ]; then
  python3 scripts/train_recipe.py coarse --data $D --run $R --config full --batch 4 --points 16384 \
    --lr ${COARSE_LR:-1e-4} --lr-decay-every ${COARSE_DECAY:-1500} --time-limit $COARSE_SECONDS --chunk 500 \
    --workers 14 --preload --device cuda 2>&1 | grep '"stage"' | cut -c1-400
  cp $R/log_coarse.csv $OUT/
fi
python3 scripts/train_recipe.py fine --data $D --run $R --config full --batch 4 --points 16384 \
  --lr ${LR:-1e-4} --lr-decay-every ${DECAY:-800} --time-limit ${TRAIN_SECONDS:-200} --chunk 500 \
  --workers 14 --preload --device cuda 2>&1 | grep '"stage"' | cut -c1-400
cp $R/log_fine.csv $OUT/
python3 scripts/train_recipe.py calibrate --data $D --run $R --which fine --max-samples 6 --device cuda | cut -c1-300
python3 scripts/train_recipe.py eval --data $H --run $R --json $OUT/eval.json --device cuda | cut -c1-300
split -b 15M $R/irhairnet_fine.pt $OUT/irhairnet.part     # rejoin: cat irhairnet.parta? > weights/irhairnet.pt
