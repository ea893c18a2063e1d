# Installs Warp from the staged parts, then the two physics benchmarks (see bench/device/README.md).
cd "$(dirname "$0")/../.."
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
cat /tmp/stage/warp.so.xz.part00 /tmp/stage/warp.so.xz.part01 /tmp/stage/warp.so.xz.part02 .warp/warp.so.xz.part03 > /tmp/warp.so.xz
sha256sum -c .warp/warp.so.xz.sha256 || exit 1   # written by prepare.sh (xz builds differ between machines)
tar -xJf .warp/rest.tar.xz -C /tmp/site && xz -dc /tmp/warp.so.xz > /tmp/site/warp/bin/warp.so || exit 1
python3 -c 'import warp; warp.init(); print("warp", warp.__version__)' 2>&1 | tail -2
export CURIOJAX_COMPILE_CACHE=/tmp/cc3
cj() { python3 -c 'import sys; from curiojax.cli import main; sys.exit(main())' "$@"; }
date; cj bench physics --engine warp mjx --batches 4096 --tag gpu-agree --out-dir $OUT 2>&1 | tee $OUT/physics-agree.log | tail -12
date; cj bench physics --engine warp --batches 32768 --tag gpu-warp-32k --out-dir $OUT 2>&1 | tee $OUT/physics-32k.log | tail -8
date
