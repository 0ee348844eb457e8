"""The stand simulator is deterministic and the embedded demo lot is its output."""
import hashlib
from pathlib import Path

from _shared import suite_config

from accelcal import simulate
from accelcal.run.serial import evaluate, measure

ROOT = Path(__file__).resolve().parents[1]


def tree_hashes(d):
    d = Path(d)
    return {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def test_demo_lot_is_reproducible_from_the_simulator(tmp_path):
    # make run's demo data = simulate.py demo/archive --lot LDEMO-001 --serials 4 --seed 1
    simulate.main([str(tmp_path), "--lot", "LDEMO-001", "--serials", "4", "--seed", "1"])
    assert tree_hashes(tmp_path / "LDEMO-001") == tree_hashes(ROOT / "demo/archive/LDEMO-001")


def test_different_seed_gives_different_data(tmp_path):
    stand = {"launches_s": [60, 60], "ramp": False}
    simulate.write_lot(tmp_path / "a", "L", 1, seed=1, stand=stand)
    simulate.write_lot(tmp_path / "b", "L", 1, seed=2, stand=stand)
    assert tree_hashes(tmp_path / "a") != tree_hashes(tmp_path / "b")


def test_position_one_reads_plus_g_local(tmp_path):
    # position 1: IA up, the input is g_local/g_n (not 1 g)
    st = {"launches_s": [60, 60], "ramp": False, "noise_g": 0.0, "head_error_rad": 0.0,
          "mounts": ["OA"], "setpoints_C": [20], "chamber_offset_C": 0.0, "temp_noise_C": 0.0}
    tr = simulate.write_lot(tmp_path, "L", 1, seed=3, stand=st, spread=False)
    s, t = next(iter(tr.items()))
    lines = (tmp_path / "L" / s / "tumble/OA/T+20/cycle1.csv").read_text().splitlines()
    row = [ln for ln in lines if not ln.startswith("#")][1].split(",")
    assert row[1] == "1" and row[2] == "FS"
    g = 9.8106 / 9.80665
    y_mA = (t["k0_g"] + g + t["k2_g_per_g2"] * g**2 + t["k3_g_per_g3"] * g**3) * t["K1_mA_per_g"]
    assert abs(float(row[3]) - y_mA * 1e-3 * t["sense_resistor_ohm"]) < 1e-7


def test_demo_lot_verdicts(tmp_path):
    """The demo truth (simulate.DEMO_TRUTH) puts lambdaT inside its 50 ug/degC limit by
    more than U, and the last serial's betaT1 (the paper's 520 ppm/degC, raised to 560)
    outside its 500 ppm/degC limit: three serials pass, one fails on betaT1 alone, each
    against its simulated truth (not against numbers taken from the pipeline)."""

    from accelcal.archive import lot_reader

    cfg = suite_config()
    cfg["uncertainty"]["mc_draws"] = 2000
    lot = ROOT / "demo/archive/LDEMO-001"
    meta = lot_reader.load_lot(lot)
    truths = simulate.write_lot(tmp_path, "LDEMO-001", 4, seed=1, truth=simulate.DEMO_TRUTH,
                                serial_truths=simulate.DEMO_SERIAL_TRUTHS)
    verdicts = {}
    for e in meta["serials"]:
        out = measure(lot, meta, e, cfg)
        res = evaluate(out, meta, cfg, "t", "0" * 64).results
        st = res["conformity_statement"]
        verdicts[e["serial"]] = (st["verdict"], tuple(st["failed"]), tuple(st["inconclusive"]))
        t = truths[e["serial"]]
        # the truth is what makes the verdict: betaT1 above 500 only where simulated so
        assert (t["betaT1_ppm_per_degC"] > 500) == (st["verdict"] == "fail"), e["serial"]
    assert verdicts == {"AL15-00001": ("pass", (), ()), "AL15-00002": ("pass", (), ()),
                        "AL15-00003": ("pass", (), ()), "AL15-00004": ("fail", ("betaT1",), ())}
