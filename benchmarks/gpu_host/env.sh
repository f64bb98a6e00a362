# Sourced by the run scripts on the GPU host, from the repository root: unpacks what
# arrived (once per machine, into /tmp/stash) and sets the environment.
B=${BUNDLE:-.gpu_bundle}
S=/tmp/stash; mkdir -p $S/site $S/suite $S/warpcache
[ -f $S/site/.ok ] || { [ -f $B/c1/site.tar.xz ] && xz -dc $B/c1/site.tar.xz | tar x -C $S/site && touch $S/site/.ok; }
[ -d $S/suite/.devsuite ] || { [ -f $B/c1/suite.tar.xz ] && xz -dc $B/c1/suite.tar.xz | tar x -C $S/suite; }
[ -f $B/c1/warpA ] && [ ! -f $S/warpA ] && cp $B/c1/warpA $S/
if [ -f $B/c2/warpB ] && [ -f $S/warpA ] && [ ! -d $S/site/warp ]; then
  cat $S/warpA $B/c2/warpB | xz -dc | tar x -C $S/site
fi
OUT=${OUT:-$PWD/gpu_out}; mkdir -p $OUT
# JAX would take 75 % of the card at start; MuJoCo Warp allocates beside it
export PYTHONPATH=$S/site:$PWD PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false \
  WARP_CACHE_PATH=$S/warpcache SUITE=$S/suite/.devsuite OUT
