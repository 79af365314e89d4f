"""Configuration layers and the settings the service is built from."""

from __future__ import annotations

import dataclasses

import pytest

from groundstation.config import Config, Origin, load, load_with_origins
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
        ({"TOMBO_GS_ON_STORE_FAILURE": "ignore"}, "on_store_failure must be"),
        ({"TOMBO_GS_ENCODER_STALL_MS": "nan"}, "encoder_stall_ms must be"),
        ({"TOMBO_GS_D_HOVER_M": "far"}, "d_hover_m must be a number"),
        ({"TOMBO_GS_MAP_RULE": "psychic"}, "map_rule must be 'bearing' or 'hub'"),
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


# Three valid values of every setting: (file, environment, flag). Settings with a fixed set of values
# take theirs; the rest are derived from the default's type.
CHOICES: dict[str, tuple[object, object, object]] = {
    "detector": ("ours", "seed", "ours"),
    "on_encoder_loss": ("hold", "land", "continue"),
    "on_shutdown": ("land", "none", "hold"),
    "esc_protocol": ("pwm", "dshot", "pwm"),
    "on_store_failure": ("hold", "land", "continue"),
    "viewer": ("rrd", "web", "native"),
    "log_level": ("DEBUG", "WARNING", "ERROR"),
    "geofence_lower": ("-3,-3,0", "-2,-2,0", "-1,-1,0"),
    "geofence_upper": ("3,3,3", "2,2,2", "1,1,1.5"),
    "detector_params": ({"r_collision": 0.8}, {"r_collision": 0.85}, {"r_collision": 0.9}),
    "ppr": (1024, 512, 256),
    "map_rule": ("hub", "bearing", "hub"),
}


def three_values(name: str, default: object) -> tuple[object, object, object]:
    if name in CHOICES:
        return CHOICES[name]
    if isinstance(default, bool):
        return (not default, default, not default)
    if isinstance(default, int):
        return (default + 1, default + 2, default + 3)
    if isinstance(default, float):
        return (default + 0.25, default + 0.5, default + 0.75)
    return (f"{name}-file", f"{name}-env", f"{name}-flag")


def env_text(value: object) -> str:
    if isinstance(value, dict):
        return ",".join(f"{k}={v}" for k, v in value.items())
    return str(value).lower() if isinstance(value, bool) else str(value)


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(Config)])
def test_every_setting_comes_from_each_layer_and_the_later_layer_wins(name: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """defaults -> TOML file -> TOMBO_GS_* -> flags, each layer setting only what it names, with the
    layer reported as `tombo-gs config show` reports it."""
    import tomllib

    default = getattr(Config(), name)
    from_file, from_env, from_flag = three_values(name, default)
    f = tmp_path / "gs.toml"
    if isinstance(from_file, dict):
        f.write_text(f"[groundstation.{name}]\n" + "".join(f"{k} = {v}\n" for k, v in from_file.items()))
    else:
        literal = repr(from_file) if not isinstance(from_file, bool) else str(from_file).lower()
        f.write_text(f"[groundstation]\n{name} = {literal.replace(chr(39), chr(34))}\n")
    assert tomllib.loads(f.read_text())  # the file is valid TOML
    env = {f"TOMBO_GS_{name.upper()}": env_text(from_env)}

    cfg, origins = load_with_origins(None, {})
    assert getattr(cfg, name) == default and origins[name].layer == "default"
    cfg, origins = load_with_origins(f, {})
    assert getattr(cfg, name) == from_file and origins[name].layer == "file"
    cfg, origins = load_with_origins(f, env)
    assert getattr(cfg, name) == from_env and origins[name] == Origin("env", f"TOMBO_GS_{name.upper()}")
    cfg, origins = load_with_origins(f, env, {name: from_flag})
    assert getattr(cfg, name) == from_flag and origins[name].layer == "flag"
    # a flag that was not given (None) leaves the value of the layers below it
    cfg, origins = load_with_origins(f, env, {name: None})
    assert getattr(cfg, name) == from_env and origins[name].layer == "env"


def test_config_show_names_the_layer_of_every_setting(tombo_gs: list[str], tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json
    import os
    import subprocess

    f = tmp_path / "gs.toml"
    f.write_text('[groundstation]\nserial = "/dev/ttyUSB3"\nbaud = 460800\n')
    env = {**os.environ, "TOMBO_GS_BAUD": "230400", "TOMBO_GS_TOKEN": "secret"}
    out = subprocess.run(
        [*tombo_gs, "config", "show", "--config", str(f), "--json"], capture_output=True, text=True, env=env
    )
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert rows["serial"] == {"value": "/dev/ttyUSB3", "origin": "file", "source": str(f)}
    assert rows["baud"] == {"value": 230400, "origin": "env", "source": "TOMBO_GS_BAUD"}
    assert rows["detector"]["origin"] == "default"
    assert rows["token"]["value"] == "(set)"  # never the secret itself
    text = subprocess.run([*tombo_gs, "config", "show", "--config", str(f)], capture_output=True, text=True, env=env)
    assert "[env TOMBO_GS_BAUD]" in text.stdout and "secret" not in text.stdout
