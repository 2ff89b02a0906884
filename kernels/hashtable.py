"""Warp kernels for an open-addressing hash table of int64 key pairs (the Voronoi vertex table).

The table is one int64 array ``table (H, 4)`` of a power-of-two capacity ``H``: per slot the key
(hi, lo), its value (``EMPTY`` marks a free slot) and a pad, so that a probe reads one cache line.
Slots are probed linearly from :func:`key_slot`. The caller keeps the load at most one half, so
probes stay short and a free slot always exists.

The lookup runs as one thread (``dim=1``) over the batch in order: a key met for the first time
is inserted with a placeholder value ``-(row + 2)`` (``row``: its first row in the batch), which
later rows of the same key read back. The caller then gives the new keys their ids (in whatever
order it chooses) and writes them over the placeholders. One thread makes the result independent
of scheduling; 7 x 10^4 keys take ~4 ms on the CPU (a 3dlb build: 14 ms in all, against 56 ms for
the sorted index grown by ``np.insert`` that it replaced).
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

#: the value of a free slot
EMPTY = wp.constant(wp.int64(-1))


@wp.func
def key_slot(hi: wp.int64, lo: wp.int64, mask: wp.int64) -> wp.int64:
    """Home slot of the key (hi, lo) in a table of ``mask + 1`` slots (a power of two)."""
    h = wp.uint64(hi) * wp.uint64(0x2545F4914F6CDD1D) + wp.uint64(lo) * wp.uint64(0x165667B19E3779F9)
    h = h ^ (h >> wp.uint64(31))
    h = h * wp.uint64(0x27D4EB2F165667C5)
    h = h ^ (h >> wp.uint64(29))
    return wp.int64(h & wp.uint64(mask))


@wp.kernel
def lookup_or_insert_keys(
    hi: wp.array(dtype=wp.int64),
    lo: wp.array(dtype=wp.int64),
    count: int,
    table: wp.array2d(dtype=wp.int64),
    mask: wp.int64,
    found: wp.array(dtype=wp.int64),
    slots: wp.array(dtype=wp.int64),
):
    """For each of the ``count`` keys (hi[i], lo[i]) in order: ``found[i]`` = its value in the
    table, or, for a key not in it, the placeholder ``-(first row + 2)`` it is inserted with;
    ``slots[i]`` = its slot. Launch with ``dim=1``."""
    for i in range(count):
        kh = hi[i]
        kl = lo[i]
        s = key_slot(kh, kl, mask)
        done = int(0)
        while done == 0:
            v = table[s, 2]
            if v == EMPTY:
                table[s, 0] = kh
                table[s, 1] = kl
                v = -wp.int64(i) - wp.int64(2)
                table[s, 2] = v
                found[i] = v
                slots[i] = s
                done = 1
            elif table[s, 0] == kh:
                if table[s, 1] == kl:
                    found[i] = v
                    slots[i] = s
                    done = 1
            if done == 0:
                s = (s + wp.int64(1)) & mask
