"""The vertex table's hash lookup (kernels/hashtable.py) against a dict, batch by batch."""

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
