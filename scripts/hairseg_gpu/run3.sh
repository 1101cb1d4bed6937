#!/bin/bash
# last lease: one bce_dice run, 15 loader workers, cosine over the time box
set -o pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH=.
nvidia-smi --query-gpu=name --format=csv,noheader
TL=${TL:-150}; L=bce_dice
python3 -m nets.train_hairseg train --data data/train.npz --out /tmp/runs/$L --steps 200000 --time-limit-s $TL \
    --batch-size 32 --lr 2e-3 --loss $L --workers 15 --eval-every 1500 --log-every 100 --ckpt-every 1500 --schedule time > /tmp/runs_$L.log 2>&1
tail -3 /tmp/runs_$L.log
mkdir -p $OUT/$L
cp /tmp/runs/$L/checkpoints/latest.pt /tmp/runs/$L/hairseg_best.pt /tmp/runs/$L/hairseg.pt /tmp/runs/$L/log.csv /tmp/runs/$L/val.json $OUT/$L/
cp /tmp/runs_$L.log $OUT/stdout.log
