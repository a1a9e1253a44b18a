"""One BLAS thread for the vehicle's small matrices.

The vehicle stage does thousands of operations on 8 x 8 to 18 x 18 matrices and on
8-column records (matrix exponentials, Schur forms, products). More than one BLAS thread
makes them slower, not faster: the threads are woken for each small product, and spin on
the cores the rest of the run needs. On this project's 2-core host the seed's crossing
took 60-74 ms in the vehicle and 160-205 ms in all with the default two threads, and
24-28 ms and 86-97 ms with one (``python benchmarks/bench_pipeline.py`` prints the
figures). scipy's matrix exponential of an 18 x 18 matrix also rounds otherwise with two
threads, so with one the result does not depend on the caller's thread setting.

``one_blas_thread`` (a decorator) runs a function with every BLAS library at one thread and
puts the caller's setting back afterwards. The setting is process-wide (OpenBLAS has one
thread pool per process), so the functions it guards run one at a time: a crossing asked
for by another Python thread (the app serves each page from a thread of its own) waits for
the one being computed, some tens of milliseconds. The limit is threadpoolctl's, which lets
one Python thread at a time set it: a crossing computed while another thread holds a
threadpoolctl limit of its own runs with that thread's setting.
"""

from __future__ import annotations

import functools
import threading

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread"]

_lock = threading.RLock()  # re-entrant: a guarded function may call another


@functools.cache
def _controller() -> ThreadpoolController:
    # made at the first call, when numpy's and scipy's BLAS are both loaded
    return ThreadpoolController()


def one_blas_thread(fn):
    """``fn`` run with one BLAS thread (the caller's setting restored on return), one
    call at a time in the process."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _lock, _controller().limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)
    return wrapper
