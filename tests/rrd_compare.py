"""Entity-by-entity comparison of two ``.rrd`` files (live view vs replay, windows vs one
block)."""

from __future__ import annotations

import numpy as np


def rrd_tables(path) -> dict[str, dict]:
    """Every component column of every entity: {entity: {(index, column): (times, cells)}};
    static columns (index None) once, not joined to every row of the time index."""
    import rerun as rr

    store = rr.chunk.RrdReader(str(path)).stream().collect()
    out = {}
    for entity in sorted({str(c.entity_path) for c in store.schema().component_columns()}):
        cols = {}
        for index in (None, "time"):
            tbl = store.reader(index=index, contents=entity).to_arrow_table()
            for name in tbl.column_names:
                col = tbl.column(name)
                if (name.startswith(entity + ":") and col.null_count < len(col)
                        and (None, name) not in cols):
                    times = tbl.column("time").to_pylist() if index else None
                    cols[(index, name)] = (times, col.to_pylist())
        out[entity] = cols
    return out


def _flat(x) -> list:
    if isinstance(x, list | tuple):
        return [v for y in x for v in _flat(y)]
    return [x]


def assert_same_rrd(a, b, rtol=1e-9, atol=1e-9) -> None:
    """The same entities, columns, times and values (NaN equal to NaN) in two ``.rrd``."""
    ta, tb = rrd_tables(a), rrd_tables(b)
    assert set(ta) == set(tb), (set(ta) - set(tb), set(tb) - set(ta))
    for entity in ta:
        assert set(ta[entity]) == set(tb[entity]), entity
        for key, (times_a, cells_a) in ta[entity].items():
            times_b, cells_b = tb[entity][key]
            assert times_a == times_b, (entity, key)
            fa, fb = _flat(cells_a), _flat(cells_b)
            assert len(fa) == len(fb), (entity, key)
            if all(isinstance(v, int | float) or v is None for v in fa + fb):
                xa = np.array([np.nan if v is None else v for v in fa], float)
                xb = np.array([np.nan if v is None else v for v in fb], float)
                np.testing.assert_allclose(xa, xb, rtol=rtol, atol=atol, equal_nan=True,
                                           err_msg=f"{entity} {key}")
            else:
                assert fa == fb, (entity, key)
