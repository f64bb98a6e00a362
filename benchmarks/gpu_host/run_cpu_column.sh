# The host's CPU column: one action_table run per mode in $MODES (default "rl adaptive")
# on the suite with the CPU backend, $JOBS jobs x 1 thread each (default 8; JOBS_rl,
# JOBS_adaptive, ... set one mode's count), all at once (16 cores busy). JSON lines go
# to /tmp/stash (a later call resumes them) and are copied to $OUT every 30 s, so a
# machine taken back mid-call still returns what finished. T1 = seconds allowed (300).
B=${BUNDLE:-.gpu_bundle}; . $B/c1/env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $OUT/host.txt
(nproc; lscpu | grep -E "Model name|Thread|Core|Socket") | tee -a $OUT/host.txt
export JAX_PLATFORMS=cpu XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
for m in ${MODES:-rl adaptive}; do
  j=$(eval echo \${JOBS_$m:-${JOBS:-8}})
  timeout ${T1:-300} python3 benchmarks/action_table.py --suite $SUITE --modes $m --jobs $j --threads 1 \
    --json $OUT/${m}_cpu16.json --jsonl $S/${m}_cpu16.jsonl --resume solve.backend=cpu > $OUT/${m}_cpu16.log 2>&1 &
  pids="$pids $!"
done
while sleep 30; do cp $S/*.jsonl $OUT/ 2>/dev/null; done &
CP=$!
wait $pids
kill $CP
cp $S/*.jsonl $OUT/; grep -v -i warn $OUT/*_cpu16.log | tail -30; uptime
