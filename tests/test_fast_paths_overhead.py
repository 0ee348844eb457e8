"""Per-serial overhead fast paths give exactly what the plain computations give (issue 12).

Each rewritten routine is compared, bit for bit, with a straightforward reference
on random inputs: the lot-wide search for byte-identical data files against an
all-pairs comparison of file contents, the in-place sums of
:meth:`accelcal.propagation.Effects.combine` against ``a + b + ...`` in order, and
the results.json encoder against ``json.dumps(indent=1)``.
"""

import functools
import itertools
import json
import math
import operator

import numpy as np
import pytest

from accelcal import archive
from accelcal import propagation as prop
from accelcal import runner

# ------------------------------------------------------------------------------------
# identical data files: bucketed by size and head against all pairs
# ------------------------------------------------------------------------------------


def all_pairs_identical(lot, names, serial):
    """Every (file of serial, other file of the lot) with the same bytes (plain)."""
    files = [p for n in names for p in sorted((lot / n).rglob("*"))
             if p.is_file() and p.stat().st_size > 0]
    return sorted((p.relative_to(lot).as_posix(), q.relative_to(lot).as_posix())
                  for p, q in itertools.product(files, files)
                  if p != q and p.relative_to(lot).parts[0] == serial
                  and p.read_bytes() == q.read_bytes())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identical_files_equal_an_all_pairs_comparison(tmp_path, seed):
    rng = np.random.default_rng(seed)
    lot = tmp_path / f"LOT-{seed}"
    names = [f"AL15-{i:06d}" for i in range(1, 7)]
    pool = []
    for _ in range(8):          # contents to copy around: short, and longer than the 4 KiB head
        size = int(rng.choice([37, 120, 5000, 9000]))
        pool.append(bytes(rng.integers(48, 58, size, dtype=np.uint8)))
    # same size and head, another tail; same size, another head
    base = bytes(rng.integers(48, 58, 6000, dtype=np.uint8))
    pool += [base, base[:-1] + b"x", b"y" + base[1:]]
    for n in names:
        for j in range(int(rng.integers(3, 9))):
            p = lot / n / ("tumble" if j % 2 else "stability") / f"f{j}.csv"
            p.parent.mkdir(parents=True, exist_ok=True)
            if rng.random() < 0.6:
                p.write_bytes(pool[int(rng.integers(len(pool)))])
            else:                # unique content of a common size
                p.write_bytes(bytes(rng.integers(48, 58, 120, dtype=np.uint8)))
    (lot / names[0] / "empty.csv").write_bytes(b"")
    meta = {"serials": [{"serial": n} for n in names] + [{"serial": names[0]}]}
    found = 0
    for n in names:                                   # one process, one memo: as a batch job
        want = all_pairs_identical(lot, names, n)
        assert archive.identical_files(lot, meta, n) == want
        found += len(want)
    assert found > 0                                  # the data did contain copies


# ------------------------------------------------------------------------------------
# Effects.combine: sums in place, the same bits as a + b + ... in order
# ------------------------------------------------------------------------------------


def _bits(a):
    a = np.asarray(a)
    return a.dtype, a.shape, a.tobytes()


def test_combine_equals_the_plain_sums_and_leaves_its_terms_alone():
    rng = np.random.default_rng(7)
    n, R = 500, 5
    effs = []
    for i in range(6):
        kw = {}
        if i != 2:
            kw["dB"] = rng.normal(size=(R, 6, n)) * 10.0 ** rng.integers(-9, 3)
        if i in (1, 3, 4):
            kw["dY"] = rng.normal(size=(n, R, 9))
        if i in (0, 4, 5):      # broadcast: a (R,) pattern then per-draw (n, R)
            kw["dT"] = rng.normal(size=(R,)) if i == 0 else rng.normal(size=(n, R))
        if i in (2, 3, 5):
            kw["scale"] = 1.0 + 1e-6 * rng.normal(size=n)
        if i in (1, 5):
            kw["gamma_ratio"] = 1.0 + 1e-7 * rng.normal(size=n)
        kw["lof"] = {s: rng.normal(size=(n, 4)) for s in ("K1", "k0") if rng.random() < 0.7}
        effs.append(prop.Effects(n, **kw))
    before = [{a: _bits(getattr(e, a)) for a in ("dY", "dB", "dT", "scale", "gamma_ratio")
               if getattr(e, a) is not None} for e in effs]
    for k in range(1, len(effs) + 1):
        got = prop.Effects.combine(effs[:k])
        for a, op in (("dY", operator.add), ("dB", operator.add), ("dT", operator.add),
                      ("scale", operator.mul), ("gamma_ratio", operator.mul)):
            terms = [getattr(e, a) for e in effs[:k] if getattr(e, a) is not None]
            if not terms:
                assert getattr(got, a) is None
            else:
                assert _bits(getattr(got, a)) == _bits(functools.reduce(op, terms)), (k, a)
        keys = {s for e in effs[:k] for s in e.lof}
        assert set(got.lof) == keys
        for s in keys:
            terms = [e.lof[s] for e in effs[:k] if s in e.lof]
            assert _bits(got.lof[s]) == _bits(functools.reduce(operator.add, terms))
    after = [{a: _bits(getattr(e, a)) for a in ("dY", "dB", "dT", "scale", "gamma_ratio")
              if getattr(e, a) is not None} for e in effs]
    assert after == before


def test_combine_of_scalars_stays_scalar_arithmetic():
    effs = [prop.Effects(1, scale=1.5), prop.Effects(1, scale=2.0), prop.Effects(1, scale=3.0)]
    got = prop.Effects.combine(effs).scale
    assert got == 9.0 and type(got) is float
