# Data and training at once: the coarse stage continued from the shipped weights while
# the CPU keeps building fresh samples of seed SEED into the same folder. Every training
# chunk (500 steps) re-lists the folder and preloads what is new, so the run sees several
# times more distinct samples than the build-then-train jobs (data_coarse.sh) did in the
# same device time: the fourth lease's 3,000 steps on 1,114 samples (27 views each) did not
# lower the held-out L2, and the network fits its training samples better than new ones.
# Call it again on the warm machine to go on (the run and the data folder both resume).
#   SEED (default 17000, unused so far; the seventh to eleventh leases used 12000 to 16000),
#   TRAIN_SECONDS (default 420), WAIT_SECONDS (default 60 on a fresh folder, 0 once it holds samples:
#   the head start of the data build),
#   LIGHT (default fixed; random: a light direction per sample, in its own data folder),
#   GEN_WORKERS (default 12 of the 16 cores; a resumed build skips the samples that exist,
#   so calls may use different counts),
#   LR / DECAY (default 1e-4 halved every 3,000 run steps), INIT (default
#   weights/irhairnet.pt; ignored once the run has a checkpoint).
# The builders run at nice 19 and training with 4 OpenMP threads (env.sh, start_builders).
set -eo pipefail
SEED=${SEED:-17000}
source scripts/lease/env.sh
TRAIN_SECONDS=${TRAIN_SECONDS:-420}
if ls $D/sample_*.npz >/dev/null 2>&1; then WAIT_SECONDS=${WAIT_SECONDS:-0}; else WAIT_SECONDS=${WAIT_SECONDS:-60}; fi
start_builders $((WAIT_SECONDS + TRAIN_SECONDS)) gen_train.json
sleep $WAIT_SECONDS
builders_alive
train_streamed coarse --lr ${LR:-1e-4} --lr-decay-every ${DECAY:-3000} --time-limit $TRAIN_SECONDS \
  --init ${INIT:-weights/irhairnet.pt}
wait $builders
cat $OUT/gen_train.json
cp $HOME/stream/log_coarse.csv $OUT/log_stream_coarse.csv
split -b 15M $HOME/stream/irhairnet_coarse.pt $OUT/stream.part   # rejoin: cat stream.parta? > stream.pt
