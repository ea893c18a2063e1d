# Stages two parts of the Warp library on the warm machine (see bench/device/README.md).
cd "$(dirname "$0")/../.."
mkdir -p /tmp/stage && cp .warp/warp.so.xz.part01 .warp/warp.so.xz.part02 /tmp/stage/ && ls -la /tmp/stage /tmp/site | head
