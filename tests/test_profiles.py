"""Vehicle profiles load, and bad fields are named with value and rule."""

import pytest

from chua_mission.errors import ConfigError
from chua_mission.profiles import builtin_profile_path, load_profile


@pytest.mark.parametrize("name", ["px4-multicopter", "ardupilot-copter", "emulated-ideal"])
def test_builtin_profiles_load(name):
    prof = load_profile(builtin_profile_path(name))
    assert prof.name == name
    assert prof.setpoint_rate_hz > 0


def test_px4_defaults_match_px4_parameters():
    prof = load_profile(builtin_profile_path("px4-multicopter"))
    assert (prof.xy_vel_max, prof.xy_acc_max, prof.jerk_max) == (12.0, 5.0, 8.0)
    assert (prof.z_vel_max_up, prof.z_vel_max_dn, prof.offboard_loss_timeout_s) == (3.0, 1.5, 1.0)
    assert prof.parameters["MPC_ACC_HOR_MAX"] == prof.xy_acc_max


def test_bad_limit_is_named(tmp_path):
    text = builtin_profile_path("px4-multicopter").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("xy_acc_max = 5.0", "xy_acc_max = -5.0"))
    with pytest.raises(ConfigError) as exc:
        load_profile(bad)
    assert "limits.xy_acc_max" in str(exc.value)
    assert "-5.0" in str(exc.value)
    assert "> 0" in str(exc.value)


def test_unknown_section_is_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(builtin_profile_path("px4-multicopter").read_text() + "\n[limitz]\nx = 1\n")
    with pytest.raises(ConfigError, match="limitz"):
        load_profile(bad)


def test_resolve_profile_by_name_path_and_relative_base(tmp_path):
    from chua_mission.profiles import resolve_profile

    assert resolve_profile("ardupilot-copter").flavour == "ardupilot"
    copy = tmp_path / "mine.toml"
    copy.write_text(builtin_profile_path("emulated-ideal").read_text())
    assert resolve_profile("mine.toml", base=tmp_path).name == "emulated-ideal"
    with pytest.raises(ConfigError) as exc:
        resolve_profile("no-such-profile", field="--vehicle")
    assert "--vehicle" in str(exc.value) and "no-such-profile" in str(exc.value)


def test_tuning_is_read_and_bad_tuning_is_named(tmp_path):
    assert load_profile(builtin_profile_path("px4-multicopter")).tuning == {}
    text = builtin_profile_path("px4-multicopter").read_text()
    good = tmp_path / "tuned.toml"
    good.write_text(text + "\n[tuning]\nMPC_XY_P = 1.8\n")
    assert load_profile(good).tuning == {"MPC_XY_P": 1.8}
    for table, match in (('[tuning]\nMPC_XY_P = "fast"\n', r"tuning\.MPC_XY_P = 'fast'"),
                         ("[tuning]\nMPC_XY_P_ABCDEFGHIJ = 1.0\n",
                          r"tuning\.MPC_XY_P_ABCDEFGHIJ = 1\.0: a parameter name has at most 16")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text + "\n" + table)
        with pytest.raises(ConfigError, match=match):
            load_profile(bad)
