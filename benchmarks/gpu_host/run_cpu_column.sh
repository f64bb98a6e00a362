# The host's CPU column: one action_table run per mode in $MODES (default "rl adaptive")
# on the suite with the CPU backend, $JOBS jobs x 1 thread each (default 8; JOBS_rl,
# JOBS_adaptive, ... set one mode's count), all at once (16 cores busy). JSON lines and
# chunk checkpoints go to /tmp/stash, so a later call resumes them: finished episodes are
# kept and unfinished ones go on from their last committed chunk. Both are copied to $OUT
# every 30 s (stash.tar); a fresh machine starts from $B/c1/stash.tar when one was carried
# (the CPU column needs only env.sh, this script, site.tar.xz, suite.tar.xz of $B/c1).
# T1 = seconds allowed (300). ROBOT=leap solves for the LEAP hand (robot.name=leap; files
# <mode>_leap_cpu16.*; the suite must carry its retarget_leap/ folders: make_bundle.sh with
# ROBOTS=xhand,leap).
B=${BUNDLE:-.gpu_bundle}; . $B/c1/env.sh
R=${ROBOT:-xhand}; TAG=$([ "$R" = xhand ] || echo "_$R")
# a cut-off earlier call's workers of this robot (a run for the other robot may share the host)
pkill -9 -f "benchmarks/action_table.py.*robot.name=$R"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $OUT/host.txt
(nproc; lscpu | grep -E "Model name|Thread|Core|Socket") | tee -a $OUT/host.txt
if [ -f $B/c1/stash.tar ] && ! ls $S/*_cpu16.jsonl >/dev/null 2>&1; then
  tar xf $B/c1/stash.tar -C $S && echo "seeded /tmp/stash from $B/c1/stash.tar"
fi
export JAX_PLATFORMS=cpu XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
for m in ${MODES:-rl adaptive}; do
  j=$(eval echo \${JOBS_$m:-${JOBS:-8}})
  timeout ${T1:-300} python3 benchmarks/action_table.py --suite $SUITE --modes $m --jobs $j --threads 1 \
    --json $OUT/${m}${TAG}_cpu16.json --jsonl $S/${m}${TAG}_cpu16.jsonl --resume \
    --checkpoints $S/ck_$m$TAG solve.backend=cpu robot.name=$R > $OUT/${m}${TAG}_cpu16.log 2>&1 &
  pids="$pids $!"
done
save() {  # what a later call (or a fresh machine, given stash.tar) resumes from
  f=$(cd $S && ls -d *${TAG}_cpu16.jsonl ck_*$TAG 2>/dev/null)
  [ -n "$f" ] && tar cf $OUT/stash$TAG.tar.tmp -C $S $f && mv $OUT/stash$TAG.tar.tmp $OUT/stash$TAG.tar
}
while sleep 30; do save; done &
CP=$!
wait $pids
kill $CP
pkill -9 -f "benchmarks/action_table.py.*robot.name=$R"
save; cp $S/*${TAG}_cpu16.jsonl $OUT/; grep -v -i warn $OUT/*${TAG}_cpu16.log | tail -30; uptime
