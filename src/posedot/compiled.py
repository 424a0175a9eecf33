"""How the per-pose compiled kernels are built.

numba counts references to every array a function receives or slices, at the
function's entry and exit, with an atomic operation each (~10 ns on this
machine); in a function with loops it cannot prove most of them redundant.
For the smoother's step that was most of its cost. A kernel that allocates
nothing and returns no array needs none of them: `hot` compiles it without
(numba's `_nrt` option). numba refuses at compile time, naming the line, a
`hot` function that allocates (so do the compiled functions it calls, which
it compiles under the same rule) or that takes a new array back from a call.
"""

from __future__ import annotations

from numba import njit

hot = njit(cache=True, _nrt=False)


@hot
def copy_into(dst, src):
    """dst[:] = src for 1-D views of different arrays (numba's slice assignment may allocate, for overlaps)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]
