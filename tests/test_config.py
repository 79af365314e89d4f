"""Configuration layers and the settings the service is built from."""

from __future__ import annotations

import pytest

from groundstation.config import load
from groundstation.core.errors import ConfigError


def test_layers_defaults_file_environment_flags(tmp_path) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "gs.toml"
    f.write_text('[groundstation]\nserial = "/dev/ttyUSB3"\nd_hover_m = 0.7\nmavlink = "udpin://0.0.0.0:14540"\n')
    env = {"TOMBO_GS_D_HOVER_M": "0.8", "TOMBO_GS_GEOFENCE_UPPER": "3,3,2.5", "TOMBO_GS_TOKEN": "x"}
    cfg = load(f, env, {"serial": "/dev/ttyACM0"})
    assert (cfg.serial, cfg.d_hover_m, cfg.mavlink) == ("/dev/ttyACM0", 0.8, "udpin://0.0.0.0:14540")
    planner = cfg.planner()
    assert planner.d_hover_m == 0.8 and planner.geofence.upper == (3.0, 3.0, 2.5)
    assert planner.d_trajectory_m == 0.6 and planner.l_a_m == 0.233


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({"TOMBO_GS_GEOFENCE_LOWER": "1,2"}, "geofence_lower must be three numbers"),
        ({"TOMBO_GS_GEOFENCE_LOWER": "5,0,0"}, "must be below geofence_upper"),
        ({"TOMBO_GS_ON_ENCODER_LOSS": "panic"}, "on_encoder_loss must be"),
        ({"TOMBO_GS_ON_SHUTDOWN": "flip"}, "on_shutdown must be"),
        ({"TOMBO_GS_D_HOVER_M": "far"}, "d_hover_m must be a number"),
    ],
)
def test_bad_settings_are_named(env: dict[str, str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load(None, env).planner()


def test_unknown_setting_in_a_file_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "gs.toml"
    f.write_text("serail = 'typo'\n")
    with pytest.raises(ConfigError, match="unknown setting 'serail'"):
        load(f)
