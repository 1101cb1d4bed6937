# The paper's w/o-VIFu ablation at full size with equal budgets. The two variants train
# from scratch one after the other (MAX_STEPS each, default 1500; TRAIN_SECONDS each,
# default 200, is a ceiling; a step takes about 0.08 s), then each is calibrated and, if
# $H was built, evaluated on the held-out set; the exported weights come back in 15 MB parts. On a fresh machine it builds
# $D first (GEN_SECONDS, default 90). For longer runs, one variant a call on the same warm
# machine, e.g. VARIANTS=vifu MAX_STEPS=3000 TRAIN_SECONDS=270, then VARIANTS=novifu: a run
# resumes from its checkpoint.
#
# One after the other, not side by side: two training processes on the H100 machine ran at
# a median 0.59 s a step each (0.078 s alone), with 0.18 s of batch assembly, so 220 s gave
# each only 300 steps (docs/bench/train_log_h100_side_by_side_novifu.csv, fourth lease).
set -eo pipefail
SEED=${SEED:-5000}
source scripts/lease/env.sh
if [ ! -d $D ]; then   # built once: the second variant trains on the same samples
  build_train_data ${GEN_SECONDS:-90}
fi
for v in ${VARIANTS:-vifu novifu}; do
  flag=""; [ $v = novifu ] && flag="--no-vifu"
  python3 scripts/train_recipe.py coarse --data $D --run $HOME/abl_$v --config full $flag --batch 4 \
    --points 16384 --lr 3e-4 --lr-decay-every 1000 --max-steps ${MAX_STEPS:-1500} \
    --time-limit ${TRAIN_SECONDS:-200} --chunk 500 --workers 14 --preload --device cuda 2>&1 \
    | tee $OUT/abl_$v.log | grep '"stage": "coarse"' | cut -c1-300
  cp $HOME/abl_$v/log_coarse.csv $OUT/log_abl_$v.csv
  python3 scripts/train_recipe.py calibrate --data $D --run $HOME/abl_$v --which coarse --max-samples 6 --device cuda | cut -c1-200
  if [ -d $H ]; then
    python3 scripts/train_recipe.py eval --data $H --run $HOME/abl_$v --json $OUT/eval_abl_$v.json --device cuda > /dev/null
  fi
  split -b 15M $HOME/abl_$v/irhairnet_coarse.pt $OUT/abl_$v.part   # rejoin: cat abl_$v.parta? > abl_$v.pt
done
