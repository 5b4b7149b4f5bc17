"""The benchmark of the batched kernels: nanoseconds per element of every kernel,
HT against QV, on the machine at hand.

For each kernel and each N (one that fits in cache, one that does not) it
times, interleaved in the same run so that they share the machine's state:

* ``C``: the generated ``<kernel>_batch``, timed from C (no Python per call);
* ``numba``: the generated gufunc ``spatialkernels.batch.<kernel>`` with ``out=``;
* ``hand C``: a straightforward hand-written C loop, compiled the same way
  (apply, compose and inverse only);
* ``Eigen``: the same six operations written with Eigen (Matrix3d and Vector3d,
  Quaterniond), compiled by g++ -O3 -march=native into the same library, where
  Eigen's headers and a C++ compiler are present (else skipped, saying why);
* ``numpy``: the fastest of the vectorized numpy codes a user would write
  (matmul or einsum on (N,4,4) and (N,3,3) arrays, quaternion algebra on columns);
  for the other kernels the independent reference of :mod:`spatialgen.references`;
* ``scipy``: ``scipy.spatial.transform.Rotation``, where installed (QV kernels);
* ``store floor``: the same copy by a plain loop of ordinary stores, as a
  kernel writes its outputs (memcpy's large copies use non-temporal stores);
* ``floor``: the bandwidth floor, copying the kernel's bytes with its pattern:
  ``memcpy`` of as many bytes as the kernel writes from a buffer as large as
  its inputs, then a read of the rest of that buffer (or a ``memset`` of the
  rest of the output when it writes more than it reads).

"HT/QV" (where both kernels of a pair of the paper's comparison are measured):
the measured time ratios, the two C kernels also timed interleaved in cache,
beside three predictions: the paper's operation counts, and the cycles that
llvm-mca and a port model of the core predict for the loops the compiled kernel
runs (``predict``), each scored against the interleaved ratio.

"One transform, N points" (where ht_apply or qv_apply is measured): the kernel
with T broadcast (stride 0), for a QV also the route that converts it to an HT
first, against a hand-written loop and Eigen's that turn T into a 3x3 matrix once.

Each figure is the median of ``repeats`` samples; a figure whose samples spread
(interquartile range over median) by more than ``NOISY`` is flagged ``~``. Each
round of samples takes every implementation once, in an order of its own; a
ratio of two columns is the median of their ratios within a round.

    spatialgen bench [--n 1000,1000000] [--repeats 9] [--out DIR] [--ops a,b] [--c-dir DIR]
    spatialgen bench --spec my_ops.py [...]   # a spec's operations, built and verified first

With ``--spec`` the kernels timed are a spec file's (``subject``): C, numba, the
floors and the batched forms, with the spec's reference as the numpy column, and
each pair ``ht_<x>``, ``qv_<x>`` timed interleaved beside the ratio of its counts; the
hand C, Eigen, scipy and broadcast columns, and the predictions, are the catalogue's.

The package by job: ``harness.c`` (the C timers and hand loops), ``eigen.cpp``
(the Eigen contenders) and ``harness`` (compiling and calling them),
``subject`` (what is timed: the catalogue, or a spec built for the run),
``baselines`` (numpy, scipy, hand C), ``measure`` (timers, medians), ``predict``
(cycles predicted from the compiled loops), ``tables``
(the markdown report), ``charts``, and ``command`` (``main(argv)``, the
``spatialgen bench`` command).
"""

from spatialgen.bench.command import main, run

__all__ = ["main", "run"]
