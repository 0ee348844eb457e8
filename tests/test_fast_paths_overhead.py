"""Per-serial overhead fast paths give exactly what the plain computations give (issue 12).

Each rewritten routine is compared, bit for bit, with a straightforward reference
on random inputs: the lot-wide search for byte-identical data files against an
all-pairs comparison of file contents, the in-place sums of
:meth:`accelcal.uncertainty.propagation.Effects.combine` against ``a + b + ...`` in order, and
the results.json encoder against ``json.dumps(indent=1)``.
"""

import functools
import itertools
import math
import operator

import numpy as np
import pytest

from accelcal.archive import copy_check
from accelcal.run import job_files
from accelcal.uncertainty import mc_problem
from accelcal.uncertainty import propagation as prop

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
        assert copy_check.identical_files(lot, meta, n) == want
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


# ------------------------------------------------------------------------------------
# Allan deviation intervals: the memoised EDF against allantools
# ------------------------------------------------------------------------------------


def test_memoised_edf_is_the_librarys_and_raises_as_it_does():
    import allantools

    from accelcal.science import stability

    raised = 0
    for alpha in (-3, -2, -1, 0, 1, 2):
        for m in (1, 2, 4, 16, 128):
            for N in (9, 65, 1001, 20001):
                try:
                    want = float(allantools.edf_greenhall(alpha=alpha, d=2, m=m, N=N,
                                                          overlapping=True, modified=False))
                except Exception as e:  # noqa: BLE001 - whatever the library raises
                    raised += 1
                    for _ in range(2):              # not memoised: raised every time
                        with pytest.raises(type(e)):
                            stability._edf_greenhall(alpha, m, N)
                    continue
                for _ in range(2):                  # first call and memoised call
                    got = stability._edf_greenhall(alpha, m, N)
                    assert _bits(got) == _bits(want) and type(got) is float
    assert raised > 0


# ------------------------------------------------------------------------------------
# results.json text: never a NaN or an infinity
# ------------------------------------------------------------------------------------


def _random_doc(rng, depth=0):
    r = rng.random()
    if depth > 4 or r < 0.45:
        kind = int(rng.integers(10))
        return [lambda: float(rng.normal() * 10.0 ** rng.integers(-300, 300)),
                lambda: np.float64(rng.normal()),           # a float subclass
                lambda: int(rng.integers(-10**6, 10**6)) * 10 ** int(rng.integers(0, 20)),
                lambda: True, lambda: False, lambda: None,
                lambda: "".join(chr(int(c)) for c in rng.integers(0, 0x2FF, rng.integers(0, 12))),
                lambda: "µ ± é \u2264 \U0001F600 \"q\" \\ \t",
                lambda: -0.0, lambda: 5e-324][kind]()
    if r < 0.7:
        seq = [_random_doc(rng, depth + 1) for _ in range(int(rng.integers(0, 6)))]
        return tuple(seq) if rng.random() < 0.3 else seq
    keys = ["a", "K1", "é", "", "unit", "U"] + [str(i) for i in range(5)]
    return {str(rng.choice(keys)) + str(j): _random_doc(rng, depth + 1)
            for j in range(int(rng.integers(0, 6)))}


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -math.inf, np.float64("nan")])
def test_json_bytes_refuses_non_finite_floats(bad):
    for doc in (bad, [1, bad], {"a": {"b": bad}}, {bad: 1}):
        with pytest.raises(ValueError):
            job_files.json_bytes(doc)


# ------------------------------------------------------------------------------------
# cycle files: one joined pass of the CSV reader against read_table file by file
# ------------------------------------------------------------------------------------


def _same_table(a, b):
    if isinstance(b, Exception):
        return type(a) is type(b) and a.reasons == b.reasons
    if isinstance(a, Exception):
        return False
    if a.file != b.file or a.n_comment_lines != b.n_comment_lines or a.reasons != b.reasons:
        return False
    if not np.array_equal(a.line, b.line) or set(a.columns) != set(b.columns):
        return False
    for c in b.columns:
        x, y = a.columns[c], b.columns[c]
        if x.dtype != y.dtype or x.shape != y.shape:
            return False
        if x.dtype.kind == "f" and x.tobytes() != y.tobytes():
            return False
        if x.dtype.kind == "O" and [(type(v), v) for v in x] != [(type(v), v) for v in y]:
            return False
    return True


def _cycle_file(rng, kind):
    from accelcal import simulate
    from accelcal.ingest import csv_tables

    text = simulate.tumble_cycle_csv(simulate.DEFAULT_TRUTH, simulate.DEFAULT_STAND, "OA",
                                     20.0 + rng.normal(), rng, 1000.0)
    lines = text.split("\n")
    k = [i for i, ln in enumerate(lines) if ln and ln[0].isdigit()]
    i = int(rng.choice(k))
    f = lines[i].split(",")
    if kind == "plus":                          # a '+' sign: the careful path
        f[3] = "+" + f[3]
    elif kind == "quote":                       # a quoted field
        f[2] = f'"{f[2]}"'
    elif kind == "word":                        # a value that is no number: rejected
        f[3] = "volts"
    elif kind == "nan":
        f[3] = "nan"
    elif kind == "fields":                      # a row with a field too many: rejected
        f.append("1")
    elif kind == "space":
        f[2] = f[2] + " "
    elif kind == "negzero":
        f[3] = "-0.0"
    elif kind == "back":                        # time goes backwards: rejected
        f[0] = "0"
    lines[i] = ",".join(f)
    text = "\n".join(lines)
    if kind == "crlf":
        text = text.replace("\n", "\r\n")
    elif kind == "bom":
        text = "\ufeff" + text
    elif kind == "cut":                         # last line without its end
        text = text.rstrip("\n")
    elif kind == "cutrow":                      # last row cut inside a field
        text = text.rstrip("\n")[:-7]
    elif kind == "header":
        text = text.replace("voltage_V", "voltage", 1)
    elif kind == "latin1":
        return text.encode("latin-1") + b"\xe9"
    assert csv_tables.CYCLE_COLUMNS
    return text.encode()


KINDS = ["plain", "plain", "plain", "plus", "quote", "word", "nan", "fields", "space",
         "negzero", "back", "crlf", "bom", "cut", "cutrow", "header", "latin1"]


@pytest.mark.parametrize("seed", range(6))
def test_cycles_read_together_equal_each_read_alone(seed):
    from accelcal.ingest import csv_tables, stand_files

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 20))
    kinds = ["plain"] * n if seed == 0 else [str(rng.choice(KINDS)) for _ in range(n)]
    items = [(_cycle_file(rng, k), f"S/tumble/c{i}.csv") for i, k in enumerate(kinds)]
    want = []
    for raw, rel in items:
        try:
            want.append(csv_tables.read_table(raw, rel, csv_tables.CYCLE_COLUMNS, ("stroke",)))
        except csv_tables.InputError as e:
            want.append(e)
    got = stand_files.read_cycles(items)
    assert len(got) == len(want)
    for i, (a, b) in enumerate(zip(got, want)):
        assert _same_table(a, b), (seed, i, kinds[i])
    cfg = {"min_readings": 5, "spike_k_mad": 6.0, "resolution_V": 1e-8}
    for (raw, rel), t in zip(items, got):        # parse_cycle takes the table as given
        try:
            want_c = stand_files.parse_cycle(raw, rel, cfg, 10.0)
        except csv_tables.InputError as e:
            with pytest.raises(csv_tables.InputError) as ei:
                stand_files.parse_cycle(raw, rel, cfg, 10.0, table=t)
            assert ei.value.reasons == e.reasons
            continue
        got_c = stand_files.parse_cycle(raw, rel, cfg, 10.0, table=t)
        for st in ("FS", "BS"):
            assert got_c.strokes[st].mean_V.tobytes() == want_c.strokes[st].mean_V.tobytes()
            assert got_c.strokes[st].noise_V == want_c.strokes[st].noise_V


def test_plain_cycles_take_the_joined_pass(monkeypatch):
    from accelcal.ingest import csv_tables, stand_files

    rng = np.random.default_rng(5)
    items = [(_cycle_file(rng, "plain"), f"c{i}.csv") for i in range(4)]
    calls = []
    real = csv_tables._parse_plain
    monkeypatch.setattr(csv_tables, "_parse_plain", lambda *a: calls.append(a[1]) or real(*a))
    got = stand_files.read_cycles(items)
    assert len(calls) == 1 and calls[0] == sum(t.line.size for t in got)


# ------------------------------------------------------------------------------------
# results_json.clean: exact-type shortcuts against the plain isinstance chain
# ------------------------------------------------------------------------------------


def plain_clean(o):
    if isinstance(o, dict):
        return {k: plain_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [plain_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return plain_clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


def _typed(o):
    """The value with the type of every scalar, to compare types as well."""
    if isinstance(o, dict):
        return {k: _typed(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_typed(v) for v in o]
    return (type(o), o if not (isinstance(o, float) and o != o) else "nan")


def test_clean_equals_the_plain_conversion():
    import collections

    from accelcal.science import results_json

    rng = np.random.default_rng(9)
    specials = [float("nan"), float("inf"), -math.inf, np.float64("nan"), np.float32(1.5),
                np.float32("inf"), np.int64(7), np.int32(-3), np.bool_(True), True, False, None,
                np.arange(4.0), np.array([1.0, np.nan]), np.array([[1, 2], [3, 4]]),
                np.longdouble(2.5), -0.0, 2 ** 80, "x", (1.0, np.nan),
                collections.OrderedDict(a=np.float64(1.0), b=float("nan"))]
    for _ in range(200):
        doc = _random_doc(rng)
        doc = {"d": doc, "s": [specials[int(i)] for i in rng.integers(0, len(specials), 5)]}
        assert _typed(results_json.clean(doc)) == _typed(plain_clean(doc))


def _record_file(rng, kind):
    from accelcal import simulate

    text = simulate.stability_launch_csv(simulate.DEFAULT_TRUTH, simulate.DEFAULT_STAND,
                                         1000.0, float(rng.uniform(200, 900)), 0.0, rng)
    lines = text.split("\n")
    k = [i for i, ln in enumerate(lines) if ln and ln[0].isdigit()]
    i = int(rng.choice(k))
    f = lines[i].split(",")
    if kind == "word":
        f[1] = "x"
    elif kind == "plus":
        f[1] = "+" + f[1]
    elif kind == "back":
        f[0] = "-1"
    elif kind == "overload":                     # overload codes: dropped and counted
        f[1] = "9.9E37"
    lines[i] = ",".join(f)
    text = "\n".join(lines)
    if kind == "cut":
        text = text.rstrip("\n")
    return text.encode()


@pytest.mark.parametrize("seed", range(4))
def test_records_read_together_equal_each_read_alone(seed):
    from accelcal.ingest import csv_tables, stand_files

    rng = np.random.default_rng(100 + seed)
    kinds = ["plain"] * 3 if seed == 0 else [str(rng.choice(
        ["plain", "plain", "word", "plus", "back", "overload", "cut"])) for _ in range(4)]
    items = [(_record_file(rng, k), f"S/stability/launch{i + 1}.csv")
             for i, k in enumerate(kinds)]
    got = stand_files.read_records(items)
    for (raw, rel), t, kind in zip(items, got, kinds):
        try:
            want = csv_tables.read_table(raw, rel, csv_tables.RECORD_COLUMNS)
        except csv_tables.InputError as e:
            want = e
        assert _same_table(t, want), (seed, kind)
        try:
            want_r = stand_files.parse_record(raw, rel, 10.0)
        except csv_tables.InputError as e:
            with pytest.raises(csv_tables.InputError) as ei:
                stand_files.parse_record(raw, rel, 10.0, table=t)
            assert ei.value.reasons == e.reasons
            continue
        got_r = stand_files.parse_record(raw, rel, 10.0, table=t)
        assert set(got_r) == set(want_r)
        for k, v in want_r.items():
            assert _bits(got_r[k]) == _bits(v) if isinstance(v, np.ndarray) else got_r[k] == v


# ------------------------------------------------------------------------------------
# hinge fits at fixed temperatures: the einsum image itself where every row is supported
# ------------------------------------------------------------------------------------


def _plain_fixed_hinge(P, set_name, Y):
    use = P.use[set_name]
    c = np.full((3,) + Y.shape[1:], np.nan)
    c[use] = np.einsum("um,mqn->uqn", P.H[set_name][use], Y)
    return c


@pytest.mark.parametrize("setpoints, n_use", [((-40, -10, 20, 50, 80), 3), ((20, 50, 80), 2),
                                              ((-40, 20, 21), 3)])
def test_fixed_temperature_hinge_equals_the_plain_fill(setpoints, n_use):
    rng = np.random.default_rng(len(setpoints))
    runs = [{"mount": "OA", "setpoint_C": sp, "temperature_C": sp + rng.normal(0, 0.2),
             "Y_mA": np.ones((2, 9)) + 0.01 * np.arange(9)} for sp in setpoints]
    P = mc_problem.Problem(runs, 1.0, 1000.0, 20.0)
    assert len(P.use["all"]) == n_use
    m = len(setpoints)
    big = rng.normal(1.0, 0.1, (m, 8, 700))
    for Y in (big[:, 1:5], np.ascontiguousarray(big[:, 2:4]), big[:, 3:4, :1],
              np.ascontiguousarray(np.transpose(rng.normal(size=(700, 3, m)), (2, 1, 0)))):
        got = prop._hinge_batch(P, "all", P.dT, Y)
        want = _plain_fixed_hinge(P, "all", Y)
        assert _bits(got) == _bits(want)
        assert got.flags.c_contiguous
