"""Speed, memory and accuracy benchmarks (not part of the tests): ``python -m benchmarks.run_all``
from the repository root, or one of them, ``python -m benchmarks.bench_replay``.

Importing the package holds the numerical libraries to one thread before numpy is imported
(a multi-threaded BLAS stalls under load and makes timings depend on the machine's other
jobs); child processes get the same environment (:func:`benchmarks.common.child_env`).
"""

import os

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMEXPR_NUM_THREADS")
for _var in THREAD_VARIABLES:
    os.environ[_var] = "1"
os.environ.setdefault("CI", "1")  # keeps Rerun's analytics off
