"""How many threads Mesa's software rasteriser (llvmpipe) may use in one worker process.

llvmpipe splits every render over `LP_NUM_THREADS` threads (default: every core). With several worker processes on
one machine those threads fight each other and the physics; measured here (2 cores, 256x256 LIBERO renders, see
`docs/throughput.md`), one process per core with one render thread each is the best split. Mesa reads the
variable when the GL driver starts, so a worker must set it before its first env is built; a value the user
exported is left alone.
"""

from __future__ import annotations

import os

VARIABLE = "LP_NUM_THREADS"


def render_threads(workers: int, cores: int | None = None) -> int:
    """Render threads per worker: the machine's cores shared out among the workers (at least 1)."""
    cores = cores or os.cpu_count() or 1
    return max(1, cores // max(workers, 1))


# Torch (LeRobot, OFT backbones) and BLAS read these once, at import: same share of the cores, same reason.
COMPUTE_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def configure_render_threads(workers: int, cores: int | None = None) -> str:
    """Export `LP_NUM_THREADS` (and the compute thread counts) for this process, unless already set, and return
    the render thread count in force."""
    share = str(render_threads(workers, cores))
    for name in (VARIABLE, *COMPUTE_VARIABLES):
        if name not in os.environ:
            os.environ[name] = share
    return os.environ[VARIABLE]
