"""Scenario: defaults are docs/model.md's, dicts round-trip, overrides work, every bad value is a ConfigError."""

import math

import pytest

from moisac import ConfigError, Scenario


def test_defaults_are_model_md():
    s = Scenario()
    assert (s.M, s.N, s.L) == (4, 3, 16)
    assert (s.geometry.x_max, s.geometry.y_max) == (300.0, 300.0)
    assert s.bs.position == (100.0, 150.0, 10.0)
    assert s.users.positions == ((180.0, 190.0, 0.0), (200.0, 160.0, 0.0), (170.0, 130.0, 0.0))
    assert s.geometry.target == (140.0, 230.0, 0.0)
    assert s.uav.start == (0.0, 300.0) and s.uav.altitude == 40.0 and s.uav.v_max == 30.0
    assert (s.channel.L0, s.channel.iota_bu, s.channel.iota_br, s.channel.iota_ru) == (1e-3, 4.6, 2.2, 2.2)
    assert s.channel.rician_factor == 1.0 and s.channel.noise_dbm == -90.0
    assert math.isclose(s.channel.noise_power, 1e-12)
    assert math.isclose(s.bs.p_max, 1.0)  # 30 dBm
    assert s.reward.eta == (1.0, 0.1, 2.0) and s.reward.zeta == (1.0, 1.0, 1.0) and s.reward.penalty == 50.0
    assert s.horizon.slots == 100 and s.horizon.slot_duration == 1.0
    assert s.action_dim == 2 * 4 * 3 + 16 + 2 and s.obs_dim == 1 + 3 + 9 + 3


def test_round_trip_and_overrides():
    s = Scenario()
    assert Scenario.from_dict(s.to_dict()) == s
    t = s.with_overrides({"bs.antennas": 8, "bs.power_dbm": 35})
    assert t.M == 8 and t.bs.power_dbm == 35.0 and s.M == 4  # a new scenario; the old one is unchanged
    assert Scenario.from_dict(t.to_dict()) == t
    u = Scenario.from_dict({"uav": {"altitude": 60}, "irs.lx": 2})
    assert u.uav.altitude == 60.0 and isinstance(u.uav.altitude, float) and u.L == 2 * 4
    w = Scenario.from_dict({"users": {"positions": [[10, 10, 0], [20, 30, 0]]}})
    assert w.N == 2 and w.users.positions[1] == (20.0, 30.0, 0.0)
    assert hash(w) == hash(Scenario.from_dict(w.to_dict()))  # frozen and hashable
    with pytest.raises(Exception):
        s.bs = None  # frozen


BAD = [
    ({"bs.antenas": 8}, "bs.antenas"),  # typo of a field
    ({"bss.antennas": 8}, "bss.antennas"),  # typo of a section
    ({"bs": {"antennas": 8, "oops": 1}}, "bs.oops"),
    ({"bs.antennas": 0}, "bs.antennas"),  # M < 1
    ({"bs.antennas": 2.5}, "bs.antennas"),  # wrong type
    ({"bs.antennas": True}, "bs.antennas"),
    ({"bs.power_dbm": float("inf")}, "bs.power_dbm"),  # P_max not finite
    ({"bs.power_dbm": float("nan")}, "bs.power_dbm"),
    ({"bs.power_dbm": "30"}, "bs.power_dbm"),
    ({"uav.start": [400, 0]}, "uav.start"),  # start outside the area
    ({"uav.start": [0, 1, 2]}, "uav.start"),
    ({"uav.altitude": 5}, "uav.altitude"),  # below the BS: d_br could be 0
    ({"uav.v_max": 0}, "uav.v_max"),
    ({"reward.zeta": [0, 0, 0]}, "reward.zeta"),  # all-zero zeta
    ({"reward.zeta": [1, -0.5, 0.5]}, "reward.zeta"),  # negative zeta
    ({"irs.lx": 0}, "irs.lx"),  # Lx*Ly = 0
    ({"irs.ly": 0}, "irs.ly"),
    ({"geometry.x_max": 0}, "geometry.x_max"),
    ({"geometry.target": [140, 500, 0]}, "geometry.target"),
    ({"users.positions": [[0, 0, 0], [999, 0, 0]]}, "users.positions[1]"),
    ({"users.positions": []}, "users.positions"),
    ({"users.mobility": "teleport"}, "users.mobility"),
    ({"horizon.slots": 0}, "horizon.slots"),
    ({"horizon.slot_duration": -1}, "horizon.slot_duration"),
    ({"channel.L0": -1e-3}, "channel.L0"),
    ({"mdp.evaluate_at": "later"}, "mdp.evaluate_at"),
    ({"bs": 4}, "bs"),
]


@pytest.mark.parametrize("overrides,field", BAD, ids=[f for _, f in BAD])
def test_bad_values_raise_config_error_naming_the_field(overrides, field):
    with pytest.raises(ConfigError) as e:
        Scenario.from_dict(overrides)
    assert e.value.field == field
    assert field in str(e.value)
    bad_value = next(iter(overrides.values()))
    if not isinstance(bad_value, dict):  # the value is named, unless the key is what is wrong (issue 38)
        assert repr(bad_value)[:3] in str(e.value) or "got" in str(e.value) or "unknown scenario field" in str(e.value)


def test_config_error_with_source_names_the_file():
    with pytest.raises(ConfigError) as e:
        Scenario.from_dict({"bs.antennas": -1})
    err = e.value.with_source("studies/fig6.toml")
    assert str(err).startswith("studies/fig6.toml: bs.antennas") and err.field == "bs.antennas"


def test_field_names_cover_every_section():
    names = Scenario.field_names()
    assert "bs.antennas" in names and "reward.zeta" in names and "uav.v_a" in names
    s = Scenario()
    for n in names:  # every listed field can be set to its own value
        sec, f = n.split(".")
        v = s.to_dict()[sec][f]
        assert Scenario.from_dict({n: v}) == s
