"""Run by tests/test_shard.py as one of several processes of `jax.distributed` on this host (CPU, gloo).

argv: PROCESS_ID NUM_PROCESSES PORT CACHE_DIR. Builds `DIST` (a small dataset of the C engine) with the
poses spread over every process's device and the C labels over every process; prints its npz path."""
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))


def main() -> int:
    pid, n, port, cache = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=n, process_id=pid)
    from curiojax.data import build as D
    from test_shard import DIST
    assert jax.process_count() == n and len(jax.devices()) == n
    print(D.build_dataset(DIST, cache, progress=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
