"""How waiting OpenMP threads behave: set once per process, before a runtime starts.

A sheared step opens three parallel regions in quick succession (the drift, the forces, their
reduction). A thread that sleeps between them has to be woken for each, which costs far more
than an empty region with spinning threads (docs/md.md gives the measured numbers). Spinning
without a bound (``ACTIVE``, or libgomp's long default) steals the core a partner needs when
other work runs. Hence the default here: libgomp's threads spin a bounded count (long enough to
cover the gaps within a step) and then sleep; the LLVM and Intel runtimes, which have no spin count, sleep at
once (``KMP_BLOCKTIME=0``). A policy the user set wins: ``OMP_WAIT_POLICY=PASSIVE`` on a machine
shared with other jobs (``.ci/run`` does), ``ACTIVE`` on one you have to yourself.
"""

from __future__ import annotations

import os

__all__ = ["SPINCOUNT", "set_wait_policy", "using_threads"]

#: barrier spins of libgomp before a waiting thread sleeps: covers the gaps between the regions
#: of one step, not the time between steps
SPINCOUNT = 10000


def set_wait_policy() -> None:
    """The bounded spin above, unless ``OMP_WAIT_POLICY`` is set (then nothing changes);
    ``GOMP_SPINCOUNT`` and ``KMP_BLOCKTIME`` set by the user are kept. Takes effect in the
    runtimes loaded after the call: numba's OpenMP layer starts at the first parallel kernel,
    the LAMMPS wheel's copy of libgomp with its first instance."""
    if "OMP_WAIT_POLICY" in os.environ:
        return
    os.environ.setdefault("GOMP_SPINCOUNT", str(SPINCOUNT))
    os.environ.setdefault("KMP_BLOCKTIME", "0")


class using_threads:
    """Run numba kernels with ``n`` threads inside the block, restoring the previous count
    (numba is imported only here: this module must not start a runtime at import)."""

    def __init__(self, n: int):
        self.n = n

    def __enter__(self):
        import numba

        self.prev = numba.get_num_threads()
        numba.set_num_threads(self.n)

    def __exit__(self, *exc):
        import numba

        numba.set_num_threads(self.prev)
        return False
