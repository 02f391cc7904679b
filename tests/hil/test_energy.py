"""The load-oscillation energy of Table IV (hil/energy.py) against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.energy import TABLE_IV, load_energy, swing_energy_j
from plant.models import G_MPS2, LOAD_KG, TETHER_M

MGL = LOAD_KG * G_MPS2 * TETHER_M  # 0.2737 J


def plant_log(t, theta, phi, dtheta, dphi) -> pd.DataFrame:
    return pd.DataFrame({"t_sim_s": t, "x_px": 0.0, "x_theta": theta, "x_phi": phi, "x_dtheta": dtheta, "x_dphi": dphi})


def free_swing(amplitude_rad: float, n: int, plane: str) -> pd.DataFrame:
    """States of a fixed-pivot pendulum swinging to ``amplitude_rad`` in the θ (or φ) plane:
    the rate from energy conservation, θ̇² = 2 g/L (cosθ − cosθ0), signs alternating."""
    a = np.linspace(-amplitude_rad, amplitude_rad, n)
    rate = np.sqrt(np.maximum(0.0, 2 * G_MPS2 / TETHER_M * (np.cos(a) - math.cos(amplitude_rad))))
    rate *= np.where(np.arange(n) % 2, 1.0, -1.0)
    zero = np.zeros(n)
    t = np.arange(n) * 0.01
    return plant_log(t, a, zero, rate, zero) if plane == "theta" else plant_log(t, zero, a, zero, rate)


@pytest.mark.parametrize("plane", ["theta", "phi"])
def test_a_free_pendulum_swing_has_the_closed_form_energy_throughout(plane: str) -> None:
    amplitude = math.radians(12.36)
    out = load_energy(free_swing(amplitude, 501, plane))
    expected = MGL * (1 - math.cos(amplitude))  # 6.34 mJ
    assert out["energy_mean_j"] == pytest.approx(expected, rel=1e-9)
    assert out["energy_max_j"] == pytest.approx(expected, rel=1e-9)
    assert out["work_positive_j"] < 1e-12  # a conserved swing gains nothing
    assert out["max_swing_deg"] == pytest.approx(12.36)
    assert expected == pytest.approx(0.006344, abs=2e-6)


def test_the_kinetic_term_is_the_load_speed_relative_to_the_body() -> None:
    # at θ = 0.3, φ = 0.2 with rates 0.5, -0.7 rad/s: compare with ½ m |d/dt r|² by finite difference
    theta, phi, dth, dph = 0.3, 0.2, 0.5, -0.7

    def r(th, ph):
        return TETHER_M * np.array([math.sin(th) * math.cos(ph), math.sin(ph), -math.cos(th) * math.cos(ph)])

    h = 1e-6
    v = (r(theta + dth * h, phi + dph * h) - r(theta - dth * h, phi - dph * h)) / (2 * h)
    kinetic = 0.5 * LOAD_KG * v @ v
    potential = LOAD_KG * G_MPS2 * (r(theta, phi)[2] + TETHER_M)  # height above the hanging rest
    assert swing_energy_j(theta, phi, dth, dph) == pytest.approx(kinetic + potential, rel=1e-8)
    assert swing_energy_j(0.0, 0.0, 0.0, 0.0) == 0.0


def test_mean_max_and_positive_work_of_a_swing_pumped_up_then_damped() -> None:
    # E rises linearly to 4 mJ over 2 s, then falls linearly to 0 over 2 s (θ̇ = 0: all potential)
    t = np.linspace(0.0, 4.0, 401)
    e = np.where(t <= 2.0, 0.004 * t / 2.0, 0.004 * (4.0 - t) / 2.0)
    theta = np.arccos(1.0 - e / MGL)
    zero = np.zeros_like(t)
    out = load_energy(plant_log(t, theta, zero, zero, zero))
    assert out["energy_mean_j"] == pytest.approx(0.002, rel=1e-9)  # the trapezoid is exact for linear pieces
    assert out["energy_max_j"] == pytest.approx(0.004, rel=1e-9)
    assert out["work_positive_j"] == pytest.approx(0.004, rel=1e-9)
    assert out["duration_s"] == 4.0
    first_half = load_energy(plant_log(t, theta, zero, zero, zero), t_end_s=2.0)
    assert first_half["energy_mean_j"] == pytest.approx(0.002, rel=1e-9) and first_half["duration_s"] == 2.0


def test_table_iv_energies_are_below_the_peak_potential_for_convex_sum() -> None:
    """The reason for the time-average reading (module docstring): at Convex Sum's max swing
    the peak potential alone is twice its Table IV energy."""
    row = TABLE_IV["convex-sum"]
    assert MGL * (1 - math.cos(math.radians(row["max_swing_deg"]))) > 2 * row["energy_j"]


def test_missing_columns_and_empty_selections_are_refused() -> None:
    with pytest.raises(ValueError, match=r"no column 'x_theta'"):
        load_energy(pd.DataFrame({"t_sim_s": [0.0], "x_px": [1.0]}))
    with pytest.raises(ValueError, match=r"t_end_s=-1.0: no rows"):
        load_energy(free_swing(0.1, 10, "theta"), t_end_s=-1.0)


@settings(max_examples=40, deadline=None)
@given(amplitude_deg=st.floats(0.5, 60.0), n=st.integers(3, 300))
def test_any_free_swing_conserves_its_closed_form_energy(amplitude_deg: float, n: int) -> None:
    amplitude = math.radians(amplitude_deg)
    out = load_energy(free_swing(amplitude, n, "theta"))
    assert out["energy_mean_j"] == pytest.approx(MGL * (1 - math.cos(amplitude)), rel=1e-9)
