"""Temperature hysteresis hT of the bias from the thermal ramp."""
from __future__ import annotations

import io
import pathlib

import numpy as np
import pytest
import yaml
from _shared import suite_config

from accelcal import simulate
from accelcal.run.serial import measure
from accelcal.science import hysteresis

ROOT = pathlib.Path(__file__).resolve().parents[1]


def load_cfg():
    return suite_config()


def simulated_loop_width(stand, hT_g):
    """Full width of the simulator's loop, from its own profile and state equation.

    The simulator drives a hysteresis state h (-1 heating, +1 cooling) that
    relaxes over ``hysteresis_width_C`` and adds 0.5*hT*h to the bias.  The
    ramp goes T0 -> Tmax (heating), Tmax -> Tmin (cooling), Tmin -> T0
    (heating).  The width is the largest cooling-minus-heating separation at
    the same temperature, noise free.
    """
    _, T = simulate.ramp_temperature_profile(stand)
    w = stand["hysteresis_width_C"]
    h = np.zeros(T.size)
    for i in range(1, T.size):
        target = -1.0 if T[i] > T[i - 1] else 1.0
        h[i] = target + (h[i - 1] - target) * np.exp(-abs(T[i] - T[i - 1]) / w)
    b = 0.5 * hT_g * h
    i_max, i_min = int(np.argmax(T)), int(np.argmin(T))
    up1, down, up2 = slice(0, i_max + 1), slice(i_max, i_min + 1), slice(i_min, None)
    grid = np.linspace(T.min(), T.max(), 2001)
    bd = np.interp(grid, T[down][::-1], b[down][::-1])
    width = 0.0
    for up in (up1, up2):
        Tu, bu = T[up], b[up]
        inside = (grid >= Tu.min()) & (grid <= Tu.max())
        width = max(width, float(np.max(np.abs(bd[inside] - np.interp(grid[inside], Tu, bu)))))
    return width


def ramp_bias(truth, stand, seed=0):
    """Simulated ramp.csv converted to bias in g with the true K1(T)."""
    rng = np.random.default_rng(seed)
    R = 1000.0
    txt = simulate.thermal_ramp_csv(truth, stand, R, rng)
    a = np.loadtxt(io.StringIO(txt), delimiter=",", skiprows=1)
    t, V, T = a[:, 0], a[:, 1], a[:, 2]
    K1 = np.array([simulate.coefficients_at(truth, x, stand["reference_temperature_C"], "OA")
                   ["K1"] for x in T])
    return t, V / R * 1e3 / K1, T


@pytest.mark.parametrize("stand_over, truth_over", [
    ({}, {}),                                              # default: saturated loop
    ({"noise_g": 3e-5}, {}),                               # 6x the readout noise
    ({"hysteresis_width_C": 40.0}, {}),                    # loop far from saturation
    ({"setpoints_C": [-40, -10, 20, 50, 80], "ramp_rate_C_per_min": 2.0}, {"hT_g": 1e-4}),
])
def test_hT_within_30_percent_of_simulated_loop(stand_over, truth_over):
    stand = {**simulate.DEFAULT_STAND, **stand_over}
    truth = {**simulate.DEFAULT_TRUTH, **truth_over}
    width = simulated_loop_width(stand, truth["hT_g"])
    t, b, T = ramp_bias(truth, stand)
    hy = hysteresis.hysteresis(t, b, T, stand["reference_temperature_C"],
                               load_cfg()["hysteresis"])
    assert hy["entry"]["unit"] == "g"
    assert hy["entry"]["value"] == pytest.approx(width, rel=0.30)
    assert {lg["direction"] for lg in hy["legs"]} == {"heating", "cooling"}


def test_raw_maximum_would_be_fooled_by_noise():
    """Smoothing matters: the largest raw reading separation overstates a noisy loop."""
    stand = {**simulate.DEFAULT_STAND, "noise_g": 3e-5}
    truth = simulate.DEFAULT_TRUTH
    width = simulated_loop_width(stand, truth["hT_g"])
    t, b, T = ramp_bias(truth, stand)
    hy = hysteresis.hysteresis(t, b, T, 20.0, {"bin_C": 2.0, "min_per_bin": 3})
    raw = hysteresis.hysteresis(t, b, T, 20.0, {"bin_C": 0.01, "min_per_bin": 1})
    assert abs(hy["entry"]["value"] / width - 1) < 0.1
    assert raw["entry"]["value"] > 1.3 * width


def test_no_hysteresis_gives_small_hT():
    truth = {**simulate.DEFAULT_TRUTH, "hT_g": 0.0}
    t, b, T = ramp_bias(truth, simulate.DEFAULT_STAND)
    hy = hysteresis.hysteresis(t, b, T, 20.0, load_cfg()["hysteresis"])
    assert hy["entry"]["value"] < 0.05 * simulate.DEFAULT_TRUTH["hT_g"]
    assert hy["noise_g"] < 5e-6


def test_legs_skip_dwell():
    """Dwells at the turning points belong to no leg."""
    T = np.concatenate([np.linspace(20, 80, 361), np.full(100, 80.0),
                        np.linspace(80, -40, 721)[1:], np.full(100, -40.0),
                        np.linspace(-40, 20, 361)[1:]])
    t = np.arange(T.size) * 5.0
    legs = hysteresis.split_legs(t, T + np.random.default_rng(1).normal(0, 0.01, T.size))
    assert [lg["direction"] for lg in legs] == [1, -1, 1]
    assert legs[0]["T_max_C"] > 79 and legs[1]["T_min_C"] < -39


def test_pipeline_hT_and_absent_ramp(tmp_path):
    cfg = load_cfg()
    for lot, stand in (("LRAMP", {}), ("LNORAMP", {"ramp": False})):
        truths = simulate.write_lot(tmp_path, lot, 1, seed=13, stand=stand)
        meta = yaml.safe_load((tmp_path / lot / "lot.yaml").read_text())
        out = measure(tmp_path / lot, meta, meta["serials"][0], cfg)
        hT = out.results["coefficients"]["hT"]
        assert hT["unit"] == "g"
        if stand.get("ramp", True):
            tr = truths[meta["serials"][0]["serial"]]
            width = simulated_loop_width(simulate.DEFAULT_STAND, tr["hT_g"])
            assert hT["value"] == pytest.approx(width, rel=0.30)
        else:
            assert hT["value"] is None and "ramp" in hT["reason"]
