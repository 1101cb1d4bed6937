# One call on a warm machine that holds $D and $H (after data_coarse.sh): the paper's
# w/o-VIFu ablation at full size with equal budgets. Both variants train from scratch side
# by side on the one GPU, MAX_STEPS each (default 2400; TRAIN_SECONDS, default 420, is a
# ceiling), then each is calibrated and evaluated on the held-out set.
set -e
source scripts/lease/env.sh
for v in vifu novifu; do
  flag=""; [ $v = novifu ] && flag="--no-vifu"
  python3 scripts/train_recipe.py coarse --data $D --run $HOME/abl_$v --config full $flag --batch 4 \
    --points 16384 --lr 3e-4 --lr-decay-every 1500 --max-steps ${MAX_STEPS:-2400} \
    --time-limit ${TRAIN_SECONDS:-420} --chunk 300 --workers 7 --preload --device cuda \
    > $OUT/abl_$v.log 2>&1 &
done
wait
for v in vifu novifu; do
  grep '"stage"' $OUT/abl_$v.log | tail -1 | cut -c1-300
  cp $HOME/abl_$v/log_coarse.csv $OUT/log_abl_$v.csv
  python3 scripts/train_recipe.py calibrate --data $D --run $HOME/abl_$v --which coarse --max-samples 6 --device cuda | cut -c1-300
  python3 scripts/train_recipe.py eval --data $H --run $HOME/abl_$v --json $OUT/eval_abl_$v.json --device cuda | cut -c1-300
done
