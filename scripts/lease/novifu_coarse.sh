# The plain-bridge IRHairNet (no VIFu) trained long: in the fifth lease's full-size
# ablation it was far ahead of VIFu after 2,500 steps each (held-out IoU 0.734 against
# 0.489, L2 0.325 against 0.404). One call: the held-out set (once), fresh training data,
# the coarse stage without VIFu, calibration, evaluation, the weights back in 15 MB parts.
# Call it again on the warm machine to go on: the run resumes its checkpoint, and more
# data is built first unless GEN_SECONDS=0.
#   SEED (dataset seed, default 11000, the sixth lease's: pass another for new data),
#   GEN_SECONDS (default 150),
#   TRAIN_SECONDS (default 300), INIT (exported weights to start from when the run has no
#   checkpoint yet, e.g. the carried ablation weights; default: from scratch),
#   LR / DECAY (default 3e-4 halved every 1,500 steps from scratch; pass a lower LR with INIT;
#   a resumed call follows the LR / DECAY it is given: lr = LR * 0.5 ** (step // DECAY))
# Sixth lease (weights/README.md, "Sixth lease"): INIT=abl_novifu LR=1.5e-4 DECAY=2000 to
# 7,500 run steps (10,000 from scratch) in two calls on 765 samples, then 3,500 more from
# those weights in a fresh run (lr 6e-5, halved every 2,500) on 1,189: held-out L2 0.264
# against the shipped 0.268, but a worse real-image metric on the example portrait and its
# variants, so not shipped.
set -eo pipefail
SEED=${SEED:-11000}
source scripts/lease/env.sh
RUN=$HOME/novifu
[ -d $H ] || build_held_data
[ "${GEN_SECONDS:-150}" = 0 ] || build_train_data ${GEN_SECONDS:-150}
init=""; [ -n "$INIT" ] && init="--init $INIT"   # ignored once $RUN has a checkpoint
python3 scripts/train_recipe.py coarse --data $D --run $RUN --config full --no-vifu --batch 4 \
  --points 16384 --lr ${LR:-3e-4} --lr-decay-every ${DECAY:-1500} --time-limit ${TRAIN_SECONDS:-300} \
  --chunk 500 --workers 14 --preload --device cuda $init 2>&1 | grep '"stage": "coarse"' | cut -c1-400
cp $RUN/log_coarse.csv $OUT/log_novifu.csv
python3 scripts/train_recipe.py calibrate --data $D --run $RUN --which coarse --max-samples 6 --device cuda | cut -c1-200
python3 scripts/train_recipe.py eval --data $H --run $RUN --json $OUT/eval_novifu.json --device cuda | cut -c1-300
split -b 15M $RUN/irhairnet_coarse.pt $OUT/novifu.part   # rejoin: cat novifu.parta? > novifu.pt
