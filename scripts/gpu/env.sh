# Sourced by the GPU training jobs (run from the repository root on the GPU box).
# Every setting is an environment variable with a default:
#   WORK      (default $HOME/hdhair-gpu): data, runs and kernel cache live here; it survives
#             between calls, so a job called again resumes what is there
#   RESULTS   (default $WORK/results): logs, JSON summaries and exported weights are copied
#             here after each job (point it at a synced or mounted folder on a spot box)
#   SEED      dataset seed of the training samples (default 17000; 9000 is the held-out set)
#   LIGHT     render light, fixed (default) or random (its own data folder)
#   STYLES    style families: base (default, the 7 of the shipped weights), all (the 12) or a
#             comma list; RENDER: plain (default) or photo. Other than the defaults, each
#             combination gets its own data folder.
#   GEN_WORKERS  sample builders run beside training (default: CPU cores - 4, at least 1)
export PYTHONPATH=$PWD:$PYTHONPATH PYTHONUNBUFFERED=1
WORK=${WORK:-$HOME/hdhair-gpu}
RESULTS=${RESULTS:-$WORK/results}
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-$WORK/warpcache}
mkdir -p "$WORK" "$RESULTS" "$WARP_CACHE_PATH"
SEED=${SEED:-17000}
D=$WORK/data_s${SEED}; [ "${LIGHT:-fixed}" = random ] && D=${D}_light_random
[ "${STYLES:-base}" = base ] || D=${D}_styles_$(echo "$STYLES" | tr ',' '-')
[ "${RENDER:-plain}" = plain ] || D=${D}_render_${RENDER}
RUN=$WORK/run_s${SEED}
cores=$(nproc 2>/dev/null || echo 8)
GEN_WORKERS=${GEN_WORKERS:-$(( cores > 5 ? cores - 4 : 1 ))}
python3 -c "import warp, trimesh, torch; assert torch.cuda.is_available()" 2>/dev/null || {
  echo "needs warp-lang, trimesh and a CUDA torch: pip install -e . first"; exit 1; }

# start_builders SECONDS: GEN_WORKERS sample builders of seed $SEED into $D in the
# background at nice 19 (training keeps its speed), starting no sample after SECONDS.
start_builders() {
  nice -n 19 python3 scripts/train_recipe.py data --out "$D" --count 20000 --seed $SEED \
    --workers $GEN_WORKERS --device cpu --light ${LIGHT:-fixed} --styles ${STYLES:-base} --render ${RENDER:-plain} \
    --time-limit $1 > "$RESULTS/build_s${SEED}.json" &
  builders=$!
}
# builders_alive: after the head start, stop when the folder still holds no sample.
builders_alive() {
  ls "$D"/sample_*.npz >/dev/null 2>&1 && return 0
  if kill -0 $builders 2>/dev/null; then kill $builders; echo "no sample in $D after the head start"
  else echo "the sample builders exited and $D holds no sample: see $RESULTS/build_s${SEED}.json"; fi
  exit 1
}
# train_streamed STAGE ARGS...: STAGE (coarse | fine) of the run $RUN on the folder the
# builders fill; each 500-step chunk ends in a checkpoint and preloads the new samples.
train_streamed() {
  local stage=$1; shift
  OMP_NUM_THREADS=4 python3 scripts/train_recipe.py $stage --data "$D" --run "$RUN" --config full \
    --batch 4 --points 16384 --chunk 500 --workers 4 --preload --device cuda "$@" 2>&1 \
    | grep '"stage"' | cut -c1-300
}
