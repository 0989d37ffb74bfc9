# Sourced by the scripts: runs the idempotent set-up, then puts the venv's python first on PATH.
# The build finds libtorch through .cargo/config.toml (LIBTORCH=.venv/torch) and embeds an rpath,
# so nothing else needs to be set.
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup"
export PATH="$root/.venv/bin:$PATH"
if [ -z "${GHOSTPOINT_SHARED:-}" ] && [ -d "$root/../shared" ]; then
  export GHOSTPOINT_SHARED="$(cd "$root/../shared" && pwd)"
fi
cd "$root"
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"  # libgomp busy-waits otherwise, starving the loader threads
