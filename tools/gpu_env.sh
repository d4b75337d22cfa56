# Sourced by tools/gpu_session.sh and tools/gpu_job.sh on the GPU machine: the wheel bundle's environment, the
# repository on PYTHONPATH, and the carried Warp kernel cache (.gpu/warpcache.tgz, an archive of warp/ under
# ~/.cache) restored unless ~/.cache/warp already exists.
[ -f /tmp/alas_gpu_env ] && . /tmp/alas_gpu_env
export PYTHONPATH=$PWD:${PYTHONPATH:-}
export WARP_CACHE_PATH=${WARP_CACHE_PATH:-$HOME/.cache/warp}
if [ -f .gpu/warpcache.tgz ] && [ ! -d "$HOME/.cache/warp" ]; then
  mkdir -p "$HOME/.cache" && tar -xzf .gpu/warpcache.tgz -C "$HOME/.cache" && echo "gpu_env: warp kernel cache restored"
fi
