"""segment_maxima's memory of its last two calls: a row seen there gives the values computed for it,
found by a hash of its bits and compared bit for bit, so rows whose hashes collide, NaN rows and
0.0 against -0.0 all give what a fresh computation gives."""

import numpy as np
import pytest

from cpm_traffic.trajectory import checks


def _rows(rng, s):
    p0 = rng.normal(size=(s, 2))
    return p0, rng.normal(size=(s, 2)), p0 + rng.normal(size=(s, 2)) * 0.1, rng.normal(size=(s, 2)), np.full(s, 0.2)


def _fresh(args):
    return checks._segment_maxima(*args, 16)


@pytest.mark.parametrize("collide", [False, True])
def test_remembered_rows_give_the_fresh_values_bit_for_bit(monkeypatch, collide):
    if collide:  # every row the same hash: only the bit comparison tells them apart
        monkeypatch.setattr(checks, "_row_hash", lambda bits: np.zeros(bits.shape[0], dtype=np.uint64))
    monkeypatch.setattr(checks, "_LAST_MAXIMA", {})
    rng = np.random.default_rng(7)
    pool = [np.concatenate(z) for z in zip(*(_rows(rng, 40), _rows(rng, 40)))]
    pool[1][3] = np.nan  # a NaN row (its bits are its key) ...
    pool[0][5], pool[0][6] = [0.0, 1.0], [-0.0, 1.0]  # ... and rows that differ in the sign of a zero only
    pool[2][5], pool[2][6] = [0.5, 0.5], [0.5, 0.5]
    calls = 0
    for _ in range(30):
        idx = rng.choice(80, size=int(rng.integers(1, 60)), replace=True)
        args = tuple(a[idx] for a in pool)
        k, a = checks.segment_maxima(*args)
        fk, fa = _fresh(args)
        assert k.tobytes() == fk.tobytes() and a.tobytes() == fa.tobytes()
        k[:] = -1.0  # (the caller's arrays are its own: the memory keeps copies)
        calls += 1
    assert calls == 30 and len(checks._LAST_MAXIMA[16]) == 2


def test_a_repeated_call_computes_nothing(monkeypatch):
    monkeypatch.setattr(checks, "_LAST_MAXIMA", {})
    args = _rows(np.random.default_rng(1), 25)
    want = checks.segment_maxima(*args)
    monkeypatch.setattr(checks, "_segment_maxima", lambda *a: pytest.fail("computed a remembered row"))
    got = checks.segment_maxima(*(x[::-1] for x in args))
    assert got[0].tobytes() == want[0][::-1].tobytes() and got[1].tobytes() == want[1][::-1].tobytes()
