# Next call after stream_coarse.sh on the same warm machine: the fine stage on the new
# coarse features while the builders go on adding samples of the same seed, then
# calibration and the weights back in 15 MB parts. Seventh lease: TRAIN_SECONDS=330 gave
# 2,000 fine steps (weights/README.md, "Seventh lease").
# On a machine where stream_coarse.sh has not run (no $HOME/stream/irhairnet_coarse.pt),
# the fine stage starts from INIT (default weights/irhairnet.pt: its coarse part frozen,
# its fine part trained on), after a WAIT_SECONDS head start of the builders when the data
# folder is empty: a fine-only retrain in one call (e.g. LIGHT=random).
#   SEED (as given to stream_coarse.sh, default 17000), TRAIN_SECONDS (default 330),
#   WAIT_SECONDS (default 60 on a fresh folder, else 0), LIGHT (default fixed),
#   GEN_WORKERS (default 12), LR / DECAY (default 1e-4 halved every 800 steps), INIT,
#   LUM_BLUR (default 0: off; e.g. 4: blur each sample's luminance input by a sigma drawn in
#   [0, 4] px, train_recipe.py fine --luminance-blur), CALIBRATE (default 1; 0 skips the
#   threshold calibration after training)
set -eo pipefail
SEED=${SEED:-17000}
source scripts/lease/env.sh
TRAIN_SECONDS=${TRAIN_SECONDS:-330}
if ls $D/sample_*.npz >/dev/null 2>&1; then WAIT_SECONDS=${WAIT_SECONDS:-0}; else WAIT_SECONDS=${WAIT_SECONDS:-60}; fi
init=()
[ -f $HOME/stream/irhairnet_coarse.pt ] || init=(--init ${INIT:-weights/irhairnet.pt})
start_builders $((WAIT_SECONDS + TRAIN_SECONDS - 10)) gen_fine.json
sleep $WAIT_SECONDS
builders_alive
train_streamed fine --lr ${LR:-1e-4} --lr-decay-every ${DECAY:-800} --time-limit $TRAIN_SECONDS \
  --luminance-blur ${LUM_BLUR:-0} "${init[@]}"
wait $builders
cat $OUT/gen_fine.json
cp $HOME/stream/log_fine.csv $OUT/log_stream_fine.csv
if [ "${CALIBRATE:-1}" = 1 ]; then  # CALIBRATE=0 skips it (short leases; calibrate later on the CPU)
  OMP_NUM_THREADS=4 python3 scripts/train_recipe.py calibrate --data $D --run $HOME/stream --which fine \
    --max-samples 6 --device cuda | cut -c1-300
fi
split -b 15M $HOME/stream/irhairnet_fine.pt $OUT/streamfine.part   # rejoin: cat streamfine.parta? > weights/irhairnet.pt
