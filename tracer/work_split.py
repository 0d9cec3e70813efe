"""How the parallel kernels share a batch between numba's threads.

numba's parallel loop (OpenMP layer, static schedule) gives each thread one contiguous block of
the loop's work items.  Where work items take contiguous ranges of a batch in order, each thread
then gets one part of it, one part of the image, whose paths may be longer or shorter than the
other's (docs/speed.md, section 4), and one thread waits for the other.  ``spread_chunk``
gives work item ``c`` the range whose index is ``c`` with its bits reversed, so that each
thread's ranges lie spread over the whole batch.
"""
from numba import njit


@njit(cache=True, inline="always")
def spread_chunk(c, chunks):
    """The range (of ``chunks`` equal ones) that work item ``c`` takes: ``c`` with its bits
    reversed when ``chunks`` is a power of two, else ``c``.  Thread t of T then takes the
    ranges t, t + T, t + 2T, ... (T a power of two no larger than ``chunks``)."""
    if chunks & (chunks - 1):
        return c
    x = c  # inlined into parallel loops whose index c is: never assign to it
    r = 0
    k = 1
    while k < chunks:
        r = (r << 1) | (x & 1)
        x >>= 1
        k <<= 1
    return r


def power_of_two_chunks(n: int, chunk: int) -> int:
    """The fewest ranges, a power of two of them, no longer than ``chunk`` that cover ``n`` items."""
    k = 1
    while k * chunk < n:
        k *= 2
    return k
