# $1: sweep file, $2: name of the JSON; one e2e run with the warp engine on the shared compile cache /tmp/cc4
cd "$(dirname "$0")/../.."
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
date; python3 bench/e2e.py $1 --engine warp --compile-cache /tmp/cc4 --no-warm --out /tmp/out-$2 --cache /tmp/data-$2 --json $OUT/$2.json 2>&1 | tee $OUT/$2.log | grep -v "ETA" | tail -25
du -sh /tmp/cc4/*; date
