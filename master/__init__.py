"""railquake master: scenarios, FMU orchestration, PEM/MCM drivers, results."""
import os

# OpenBLAS with two threads is many times slower than with one for the
# matrix sizes of this project on small VMs (measured: LU of 555 x 555, 4 ms
# single-threaded, 200 ms with two threads); parallelism comes from the
# process pool instead (the statistics after the batches, large products
# while the workers idle, take one thread per worker: ResultsFile.finalize).
# The variables only act if BLAS is not loaded yet;
# threadpoolctl limits the copies that already are (numpy's and scipy's).
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy  # noqa: E402,F401
import scipy.linalg  # noqa: E402,F401
from threadpoolctl import threadpool_limits as _limits  # noqa: E402

_BLAS_LIMIT = _limits(1)
