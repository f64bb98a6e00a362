# The host's CPU column: one action_table run per mode in $MODES (default "rl adaptive")
# on the suite with the CPU backend, $JOBS jobs x 1 thread each (default 8), all at once
# (16 cores busy). JSON lines go to /tmp/stash (a later call resumes them) and are copied
# to $OUT. T1 = seconds allowed (default 300).
B=${BUNDLE:-.gpu_bundle}; . $B/c1/env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $OUT/host.txt
(nproc; lscpu | grep -E "Model name|Thread|Core|Socket") | tee -a $OUT/host.txt
export JAX_PLATFORMS=cpu XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
for m in ${MODES:-rl adaptive}; do
  timeout ${T1:-300} python3 benchmarks/action_table.py --suite $SUITE --modes $m --jobs ${JOBS:-8} --threads 1 \
    --json $OUT/${m}_cpu16.json --jsonl $S/${m}_cpu16.jsonl --resume solve.backend=cpu > $OUT/${m}_cpu16.log 2>&1 &
done
wait
cp $S/*.jsonl $OUT/; grep -v -i warn $OUT/*_cpu16.log | tail -30; uptime
