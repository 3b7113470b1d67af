"""Issue 11: water-ethanol fractions on the mass basis, with densities at the mixture's temperature.

Reference values: the mass <-> volume conversion written out here by hand
with published densities (water: Tanaka et al. 2001, 997.047 kg/m^3 at 25 C;
ethanol: 785.09 kg/m^3 at 25 C, CRC Handbook), and round trips through the
package's own forward model (second method: sound_speed on the volume
fraction the mass fraction corresponds to).
"""

from __future__ import annotations

import json

import pytest

from phantomkit import ethanol
from phantomkit.cli import main

RHO_W_25, RHO_E_25 = 997.047, 785.09  # kg/m^3, independent of phantomkit's density models


def test_conversion_by_hand_at_25_c():
    # 0.1 by mass: V_e = 0.1 / 785.09, V_w = 0.9 / 997.047 -> E = V_e / (V_e + V_w) = 0.12366
    hand = (0.1 / RHO_E_25) / (0.1 / RHO_E_25 + 0.9 / RHO_W_25)
    assert ethanol.mass_to_volume_fraction(0.1, 25.0) == pytest.approx(hand, abs=2e-5)
    # 0.1269 by volume -> w = 0.1269 * 785.09 / (0.1269 * 785.09 + 0.8731 * 997.047) = 0.10269
    hand_w = 0.1269 * RHO_E_25 / (0.1269 * RHO_E_25 + 0.8731 * RHO_W_25)
    assert ethanol.volume_to_mass_fraction(0.1269, 25.0) == pytest.approx(hand_w, abs=2e-5)
    assert ethanol.volume_to_mass_fraction(0.0, 25) == 0.0 and ethanol.volume_to_mass_fraction(1.0, 25) == 1.0


@pytest.mark.parametrize("temp_c", [15.0, 25.0, 35.0])
@pytest.mark.parametrize("basis", ["volume", "mass"])
def test_round_trips_in_both_bases(temp_c, basis):
    for target in (1525.0, 1540.0, 1555.0):  # reachable at 15 C (up to 1558.9 m/s) and 35 C (from 1519.9)
        with _quiet():
            f = ethanol.fraction_for_speed(target, temp_c, basis=basis)
            assert ethanol.sound_speed(f, temp_c, basis=basis) == pytest.approx(target, abs=1e-6)
        m = ethanol.mix(1.0, f, basis=basis, temp_c=temp_c)
        on_basis = m.ethanol_volume_fraction if basis == "volume" else m.ethanol_mass_fraction
        assert on_basis == pytest.approx(f, rel=1e-12)
        # second method: the volume fraction of the amounts measured out gives the same speed
        with _quiet():
            assert ethanol.sound_speed(m.ethanol_volume_fraction, temp_c) == pytest.approx(target, abs=1e-6)
        # the same mixture, whichever basis it was asked on
        other = "mass" if basis == "volume" else "volume"
        with _quiet():
            f_other = ethanol.fraction_for_speed(target, temp_c, basis=other)
        m2 = ethanol.mix(1.0, f_other, basis=other, temp_c=temp_c)
        assert m2.ethanol_ml == pytest.approx(m.ethanol_ml, rel=1e-9)
        assert ethanol.mass_to_volume_fraction(ethanol.volume_to_mass_fraction(f, temp_c), temp_c) == \
            pytest.approx(f, rel=1e-12)


@pytest.mark.parametrize("temp_c, rho_w, rho_e", [(15.0, 999.10, 793.60), (35.0, 994.03, 776.41)])
def test_conversion_by_hand_at_15_and_35_c(temp_c, rho_w, rho_e):
    # published densities (water: Tanaka et al. 2001; pure ethanol: CRC Handbook, 0.79360 and 0.77641 g/ml),
    # not phantomkit's models: 0.1 by mass -> E = (0.1 / rho_e) / (0.1 / rho_e + 0.9 / rho_w)
    hand = (0.1 / rho_e) / (0.1 / rho_e + 0.9 / rho_w)
    assert ethanol.mass_to_volume_fraction(0.1, temp_c) == pytest.approx(hand, abs=5e-5)
    m = ethanol.mix(1.0, 0.1, basis="mass", temp_c=temp_c)
    assert m.ethanol_ml / (m.ethanol_ml + m.water_ml) == pytest.approx(hand, abs=5e-5)


def test_densities_follow_the_temperature():
    w15 = ethanol.volume_to_mass_fraction(0.12, 15.0)
    w35 = ethanol.volume_to_mass_fraction(0.12, 35.0)
    # ethanol expands faster than water: its mass share of the same volumes drops when warm
    assert w35 < w15
    m20 = ethanol.mix(1.0, 0.1, basis="mass", temp_c=20.0)
    m35 = ethanol.mix(1.0, 0.1, basis="mass", temp_c=35.0)
    assert m20.ethanol_ml != pytest.approx(m35.ethanol_ml, rel=1e-4)


def test_cli_mass_basis_is_solved_on_the_mass_basis(capsys):
    # the issue: "--speed 1560 --temp-c 25 --basis mass" gave 155 ml, which the model puts near 1566 m/s
    assert main(["ethanol", "--speed", "1560", "--temp-c", "25", "--basis", "mass", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    vol = ethanol.fraction_for_speed(1560.0, 25.0)
    assert out["mix"]["ethanol_ml"] == pytest.approx(1000 * vol, rel=1e-9)  # 126.9 ml, as on the volume basis
    assert out["mix"]["ethanol_ml"] == pytest.approx(126.9, abs=0.1)
    assert out["ethanol_fraction"] == pytest.approx(ethanol.volume_to_mass_fraction(vol, 25.0))
    assert out["speed_m_per_s"] == pytest.approx(1560.0, abs=1e-6)
    # "--fraction 0.1 --basis mass" printed 1551.8 m/s (the speed of 10 % by volume)
    assert main(["ethanol", "--fraction", "0.1", "--temp-c", "25", "--basis", "mass", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    hand_e = (0.1 / RHO_E_25) / (0.1 / RHO_E_25 + 0.9 / RHO_W_25)
    assert out["ethanol_volume_fraction"] == pytest.approx(hand_e, abs=2e-5)
    assert out["speed_m_per_s"] == pytest.approx(ethanol.sound_speed(out["ethanol_volume_fraction"], 25.0))
    assert out["speed_m_per_s"] == pytest.approx(1559.15, abs=0.05)
    assert out["mix"]["temp_c"] == 25.0  # densities at --temp-c, not at 20 C


def test_bad_basis_and_temperature():
    with pytest.raises(ValueError, match="basis"):
        ethanol.sound_speed(0.1, 25, basis="weight")
    with pytest.raises(ValueError, match="basis"):
        ethanol.fraction_for_speed(1540, 25, basis="molar")
    with pytest.raises(ValueError, match="mass_fraction"):
        ethanol.mass_to_volume_fraction(1.5, 25)
    with pytest.raises(ValueError, match="temp_c"):
        ethanol.volume_to_mass_fraction(0.1, 90)


class _quiet:
    """Silence ValidityWarning (15 and 35 C are the ends of the model's range)."""

    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("ignore")
        return self

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)
