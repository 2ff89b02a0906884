"""The vertex table's hash lookups (kernels/hashtable.py) against a dict and a scan of the rows."""

import numpy as np

from vdswarp.voronoi import _VertexTable


def test_vertex_table_matches_dict_oracle():
    rng = np.random.default_rng(3)
    n = 50  # small ball count: many repeated quadruples, in and across batches
    table = _VertexTable(n)
    ref = {}  # (quad, root) -> id
    for batch in range(40):
        m = int(rng.integers(1, 400)) if batch != 7 else 5000  # one batch past several growths
        q = np.sort(rng.integers(0, n, size=(m, 4)), axis=1)
        root = rng.integers(0, 2, size=m)
        p = rng.normal(size=(m, 3))
        t = rng.normal(size=m)
        ids, is_new = table.lookup_or_add(q, root, p, t, np.zeros(m, dtype=bool))
        # oracle: new keys get the next ids in the order of their (quadruple, root) keys
        keys = [(tuple(int(x) for x in q[i]), int(root[i])) for i in range(m)]
        new = sorted({k for k in keys if k not in ref})
        first = {}
        for i, k in enumerate(keys):
            first.setdefault(k, i)
        for k in new:
            ref[k] = len(ref)
        want = np.array([ref[k] for k in keys])
        assert np.array_equal(ids, want), batch
        assert set(np.nonzero(is_new)[0]) == {first[k] for k in new}
        assert table.size == len(ref)
    # the rows hold the first row's data of each key
    for (quad, _root), i in list(ref.items())[:200]:
        assert tuple(table.quads[i]) == quad


def test_vertex_table_finds_the_one_other_vertex_of_a_triple():
    # the triple table of _VertexTable (kernels/hashtable.py) against a scan of the rows: random
    # sorted quadruples over few balls, so that triples are shared by one, two and more rows;
    # added in batches, so that the table grows (and re-inserts its rows) on the way
    rng = np.random.default_rng(3)
    n = 12
    quads = np.stack([rng.choice(n, 4, replace=False) for _ in range(400)])
    quads = np.unique(np.sort(quads, axis=1), axis=0)
    table = _VertexTable(n)
    for lo in range(0, len(quads), 37):
        q = quads[lo:lo + 37]
        table.lookup_or_add(q, np.zeros(len(q), np.int64), np.zeros((len(q), 3)), np.zeros(len(q)),
                            np.zeros(len(q), bool))
    rows = np.repeat(np.arange(table.size), 4)
    slots = np.tile(np.arange(4), table.size)
    w, ws = table.other_ends(rows, slots)
    held = {}
    for v, q in enumerate(table.quads.tolist()):
        for s in range(4):
            held.setdefault(tuple(x for k, x in enumerate(q) if k != s), []).append((v, s))
    for v, s, got_w, got_s in zip(rows, slots, w, ws, strict=True):
        q = table.quads[v].tolist()
        others = [h for h in held[tuple(x for k, x in enumerate(q) if k != s)] if h[0] != v]
        assert (got_w, got_s) == (others[0] if len(others) == 1 else (-1, -1))
    assert (w >= 0).any() and (w < 0).any()
