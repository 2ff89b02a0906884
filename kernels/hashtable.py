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


# -- the triples of the vertices: which known vertex shares an edge's triple -------------------
#
# A second table, of int64 pairs (H, 2): per slot the triple's key (a n + b) n + c (a < b < c,
# n balls: below 2^21 balls it fits; EMPTY marks a free slot) and the codes 4 * row + slot of the
# first two vertices holding it, packed as (code1 + 1) | (code2 + 1) << 32 (0 in the high half:
# no second; MANY: three or more). 16 bytes a slot: a 3dlb build's table ends at 2^19 slots, 8 MB.

#: the high half of a triple's codes once three or more vertices hold it
MANY = wp.constant(wp.int64(0x7FFFFFFF))


@wp.func
def triple_slot(table: wp.array2d(dtype=wp.int64), mask: wp.int64, key: wp.int64) -> wp.int64:
    """The slot of ``key`` in a triple table, or the free slot where it would go."""
    s = key_slot(key, wp.int64(0), mask)
    while table[s, 0] != EMPTY:
        if table[s, 0] == key:
            return s
        s = (s + wp.int64(1)) & mask
    return s


@wp.func
def quad_triple(q0: wp.int64, q1: wp.int64, q2: wp.int64, q3: wp.int64, s: int, n: wp.int64) -> wp.int64:
    """Key of the sorted quadruple's triple that leaves out entry ``s``."""
    a = q0
    b = q1
    c = q2
    if s == 0:
        a = q1
        b = q2
        c = q3
    elif s == 1:
        b = q2
        c = q3
    elif s == 2:
        c = q3
    return (a * n + b) * n + c


@wp.kernel
def insert_triples(
    quads: wp.array2d(dtype=wp.int64),
    first: int,
    count: int,
    n: wp.int64,
    table: wp.array2d(dtype=wp.int64),
    mask: wp.int64,
    keys: wp.array(dtype=wp.int64),
):
    """Insert the four triples of the vertices ``first .. first + count - 1`` (rows of sorted
    quadruples) in order; ``keys[0]`` counts the keys in the table. Launch with ``dim=1``."""
    lo32 = wp.int64(0xFFFFFFFF)
    for v in range(first, first + count):
        for s in range(4):
            key = quad_triple(quads[v, 0], quads[v, 1], quads[v, 2], quads[v, 3], s, n)
            slot = triple_slot(table, mask, key)
            code = wp.int64(4 * v + s + 1)
            if table[slot, 0] == EMPTY:
                table[slot, 0] = key
                table[slot, 1] = code
                keys[0] = keys[0] + wp.int64(1)
            else:
                packed = table[slot, 1]
                if (packed >> wp.int64(32)) == wp.int64(0):
                    table[slot, 1] = (packed & lo32) | (code << wp.int64(32))
                else:
                    table[slot, 1] = (packed & lo32) | (MANY << wp.int64(32))


@wp.kernel
def find_other_ends(
    quads: wp.array2d(dtype=wp.int64),
    rows: wp.array(dtype=wp.int64),
    slots: wp.array(dtype=wp.int64),
    n: wp.int64,
    table: wp.array2d(dtype=wp.int64),
    mask: wp.int64,
    other: wp.array(dtype=wp.int64),
    base: int,
):
    """For the half-edge i = ``base`` + the thread id (vertex ``rows[i]``, the triple leaving out
    its entry ``slots[i]``): the code 4 * row + slot of the one other vertex that holds the
    triple, -1 when none or more than one do. Read-only on the table: parts may run in parallel."""
    i = wp.tid() + base
    v = rows[i]
    key = quad_triple(quads[v, 0], quads[v, 1], quads[v, 2], quads[v, 3], int(slots[i]), n)
    s = triple_slot(table, mask, key)
    other[i] = wp.int64(-1)
    if table[s, 0] == EMPTY:
        return
    packed = table[s, 1]
    c1 = (packed & wp.int64(0xFFFFFFFF)) - wp.int64(1)
    c2 = (packed >> wp.int64(32)) - wp.int64(1)
    if c2 == MANY - wp.int64(1):
        return
    if c1 / wp.int64(4) == v:
        c1 = c2
    if c1 >= wp.int64(0) and c1 / wp.int64(4) != v:
        other[i] = c1
