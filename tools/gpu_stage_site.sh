#!/usr/bin/env bash
# Repack the wheel bundle of ../shared/gpu/stage.sh as an installed site in three parts instead of four:
#
#   bash ../shared/gpu/stage.sh && bash tools/gpu_stage_site.sh     # from the project's root: ~3 + 5 min on 2 cores
#
# then, on the GPU machine, three calls back to back, the job appended to the third:
#   run(carry=[".gpu/s1"], command="bash .gpu/s1/recv.sh")
#   run(carry=[".gpu/s2"], command="bash .gpu/s2/recv.sh")
#   run(carry=[".gpu/s3", ".gpu/warpcache.tgz"], command="bash .gpu/s3/recv.sh && . tools/gpu_env.sh && YOUR COMMAND")
# The wheels are installed here (pip --target for CPython 3.12, the GPU image's Python) and the site is packed with
# xz -9e: 416 MiB of files installed, 104 MiB packed, against stage.sh's 160 MiB of wheels. recv.sh checks the sha256,
# unpacks into /tmp/site and writes the same /tmp/alas_gpu_env as stage.sh's receivers, so tools/gpu_env.sh and
# every later call are unchanged. Each part plus the tracked tree must fit the 64 MiB a call carries (PART_MB,
# default 40: the last, smaller part leaves room for the ~9 MiB Warp kernel cache, which with two 52 MiB parts
# fitted no call once the tree reached 12 MiB, session 32). Warp's own tests and examples (12 MiB installed) are
# left out; nothing here imports them.
set -euo pipefail
PART_MB=${PART_MB:-40}
root=$(git rev-parse --show-toplevel)
cd "$root"
recv1=.gpu/p1/recv.sh
[ -f "$recv1" ] || { echo "gpu_stage_site: no $recv1; run bash ../shared/gpu/stage.sh first" >&2; exit 1; }
n=$(sed -n 's/^# Part 1 of \([0-9]*\) .*/\1/p' "$recv1")
sum=$(sed -n 's/.*(sha256 \([0-9a-f]*\)).*/\1/p' "$recv1")
[ -n "$n" ] && [ -n "$sum" ] || { echo "gpu_stage_site: $recv1 names no part count or sha256 in its header" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for i in $(seq 1 "$n"); do cat .gpu/p"$i"/chunk."$i"; done > "$tmp/bundle.tar"
echo "$sum  $tmp/bundle.tar" | sha256sum -c --quiet
tar -xf "$tmp/bundle.tar" -C "$tmp" && rm "$tmp/bundle.tar"
PLAT="--platform manylinux_2_34_x86_64 --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
--platform manylinux_2_24_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64"
python3 -m pip install -q --no-index --no-deps --no-compile --only-binary=:all: --python-version 3.12 \
  --implementation cp $PLAT --target "$tmp/site" "$tmp"/wheels/*.whl
rm -rf "$tmp/site/warp/tests" "$tmp/site/warp/examples" "$tmp/site/bin"
tar -cf - -C "$tmp" site | xz -9e -T0 > "$tmp/site.tar.xz"
site_sum=$(sha256sum "$tmp/site.tar.xz" | cut -d' ' -f1)
rm -rf .gpu/s[0-9]*
split -b "${PART_MB}m" -d -a 1 "$tmp/site.tar.xz" "$tmp/part."
m=$(ls "$tmp"/part.* | wc -l)
i=0
for c in $(ls "$tmp"/part.* | sort); do
  i=$((i+1)); mkdir -p .gpu/s$i; mv "$c" .gpu/s$i/chunk.$i
  cat > .gpu/s$i/recv.sh <<RECV
#!/usr/bin/env bash
# Part $i of $m of the installed GPU site (tar.xz, sha256 $site_sum), made by tools/gpu_stage_site.sh.
set -e
mkdir -p /tmp/alas_site_parts
d=\$(cd "\$(dirname "\$0")" && pwd)
cp "\$d"/chunk.* /tmp/alas_site_parts/
have=\$(ls /tmp/alas_site_parts | wc -l)
if [ "\$have" -lt $m ]; then echo "gpu site: \$have of $m parts on this machine; send the next part now"; exit 0; fi
if [ ! -f /tmp/alas_gpu_env ]; then
  cat \$(ls /tmp/alas_site_parts/chunk.* | sort -t. -k2 -n) > /tmp/alas_site.tar.xz
  echo "$site_sum  /tmp/alas_site.tar.xz" | sha256sum -c --quiet
  rm -rf /tmp/site
  if command -v xz >/dev/null; then tar -xJf /tmp/alas_site.tar.xz -C /tmp
  else python3 -c "import tarfile; tarfile.open('/tmp/alas_site.tar.xz').extractall('/tmp')"; fi
  echo 'export PYTHONPATH=/tmp/site:\${PYTHONPATH:-}; export PYTHONUNBUFFERED=1' > /tmp/alas_gpu_env
fi
. /tmp/alas_gpu_env
python3 -c "import warp, mujoco, mujoco_warp, rsl_rl, hydra, trimesh; print('gpu site ready: warp', warp.__version__, 'mujoco', mujoco.__version__)"
RECV
done
du -sh .gpu/s*
tree_mb=$(( ($(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1) + 1048575) / 1048576 ))
echo "staged $m parts of <= $PART_MB MiB; the tracked tree is $tree_mb MiB, so a call carries <= $((PART_MB + tree_mb)) of its 64 MiB"
