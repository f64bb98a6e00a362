# The GPU column: build Warp's kernels once per machine (about 2 min), then one
# action_table run per mode in $MODES (default "rl adaptive"; "mpc" too) with the warp
# backend, $JOBS processes each (default 6), all at once, within $BUDGET seconds.
B=${BUNDLE:-.gpu_bundle}; . $B/c2/env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $OUT/host_gpu.txt
python3 -c "import warp; print('warp', warp.__version__)" | tee -a $OUT/host_gpu.txt || exit 1
t0=$(date +%s)
if [ ! -f $S/warm ]; then
  timeout 240 python3 benchmarks/rollout_throughput.py --json $OUT/warmup.json --backends warp \
    --mjx-batches 32 --steps 2 --min-seconds 0.2 --case $SUITE/mustard_0 2>&1 | grep -v -i warn | tail -3 \
    && touch $S/warm
fi
echo "warm-up $(( $(date +%s) - t0 )) s"
left=$(( ${BUDGET:-560} - ($(date +%s) - t0) ))
for m in ${MODES:-rl adaptive}; do
  # episodes an earlier session measured on a GPU host are not solved again
  seed=benchmarks/results/gpu_host_${m}_warp.jsonl
  [ -f $S/${m}_warp.jsonl ] || { [ -f $seed ] && cp $seed $S/${m}_warp.jsonl; }
  timeout $left python3 benchmarks/action_table.py --suite $SUITE --modes $m --jobs ${JOBS:-6} --threads 1 \
    --json $OUT/${m}_warp.json --jsonl $S/${m}_warp.jsonl --resume solve.backend=warp $EXTRA \
    > $OUT/${m}_warp.log 2>&1 &
done
wait
cp $S/*.jsonl $OUT/; grep -v -i warn $OUT/*_warp.log | tail -40
nvidia-smi --query-gpu=memory.used --format=csv; uptime
