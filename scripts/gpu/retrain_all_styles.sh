# Issue 40, part 3: retrain IRHairNet (and GrowingNet where it helps) on all 12 style
# families with photo-like renders, then judge the candidate against the shipped weights on
# a held-out set of all 12 families and on the real photos. Run from the repository root
# on a CUDA box (see README.md here); every step resumes when called again.
#   bash scripts/gpu/retrain_all_styles.sh train    # coarse then fine, TRAIN_SECONDS each (default 1800)
#   bash scripts/gpu/retrain_all_styles.sh growing  # GrowingNet on the same samples (default 900 s)
#   bash scripts/gpu/retrain_all_styles.sh judge    # held-out + photo numbers, candidate vs shipped
# Ship $RESULTS/irhairnet_fine.pt as weights/irhairnet.pt only if BOTH judge numbers improve.
set -eo pipefail
export STYLES=all RENDER=photo SEED=${SEED:-17000}
export TRAIN_SECONDS=${TRAIN_SECONDS:-1800}
source scripts/gpu/env.sh
case ${1:?usage: retrain_all_styles.sh train|growing|judge} in
train)
  bash scripts/gpu/train.sh coarse
  bash scripts/gpu/train.sh fine ;;
growing)
  OMP_NUM_THREADS=4 python3 scripts/train_recipe.py growing --data "$D" --run "$RUN" \
    --time-limit ${GROW_SECONDS:-900} --device cuda | cut -c1-300
  cp "$RUN/growingnet/growingnet.pt" "$RESULTS/" ;;
judge)
  HELD=$WORK/heldout_all_photo_s9000
  # held-out: 48 samples of all 12 families, photo-like renders, a seed never trained on
  python3 -m pipeline.cli synth --count 48 --out "$HELD" --seed 9000 --styles all --render photo --quiet
  for W in weights/irhairnet.pt "$RESULTS/irhairnet_fine.pt"; do
    python3 -m pipeline.cli eval irhairnet --data "$HELD" --weights "$W" --device cuda \
      > "$RESULTS/eval_heldout_$(basename "$(dirname "$W")")_$(basename "$W" .pt).json"
  done
  # the candidate folder: the new IRHairNet, the new GrowingNet when one was trained
  mkdir -p "$WORK/candidate" && cp "$RESULTS/irhairnet_fine.pt" "$WORK/candidate/irhairnet.pt"
  cp "$RUN/growingnet/growingnet.pt" "$WORK/candidate/" 2>/dev/null || cp weights/growingnet.pt "$WORK/candidate/"
  python3 bench/bench_real_image.py --weights weights --weights "$WORK/candidate" --device cuda \
    --json "$RESULTS/real_image_candidate.json"
  echo "held-out: $RESULTS/eval_heldout_*.json; photos: $RESULTS/real_image_candidate.json" ;;
*) echo "usage: retrain_all_styles.sh train|growing|judge"; exit 2 ;;
esac
