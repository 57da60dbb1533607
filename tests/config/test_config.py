"""The configuration: sources and their precedence, validation messages, TOML in and out."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion_core import config as config_module
from companion_core.cli import app
from companion_core.config import (
    ConfigError,
    Settings,
    check_plugins,
    find_config_file,
    load_config,
    render_toml,
)
from companion_core.registry import load_registry


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.fixture(autouse=True)
def no_standard_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep the machine's own /etc and ~/.config files out of the tests."""
    monkeypatch.setattr(config_module, "SYSTEM_CONFIG", tmp_path / "etc" / "companion.toml")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    for name in list(os.environ):
        if name.upper().startswith("COMPANION_"):
            monkeypatch.delenv(name)


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def problems(exc: pytest.ExceptionInfo[ConfigError]) -> list[str]:
    return [str(p) for p in exc.value.problems]


def test_defaults_are_those_of_the_reference_vehicle() -> None:
    settings = load_config(environ={}).settings
    assert settings.log.rate == 5.0 and settings.log.delimiter == ";"
    assert settings.log.when == "armed" and settings.log.disarm_grace == 1.0
    assert settings.log.fsync_interval == 1.0 and settings.i2c.buses == [1]
    assert settings.sensors.auto_detect and settings.sensors.compensation
    assert settings.log.connect_grace == 30.0  # a slow-booting autopilot leaves no file


def test_precedence_defaults_file_environment_flags(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml", "[log]\nrate = 2.0\nwhen = 'always'\n[i2c]\nbuses = [3]\n")
    env = {"COMPANION_LOG__RATE": "7"}
    loaded = load_config(path, {"log.rate": 9.0}, {"log.rate": "--rate"}, environ=env)
    assert loaded.settings.log.rate == 9.0
    assert loaded.origins.of("log.rate") == "flag --rate"
    loaded = load_config(path, environ=env)
    assert loaded.settings.log.rate == 7.0
    assert loaded.origins.of("log.rate") == "environment COMPANION_LOG__RATE"
    loaded = load_config(path, environ={})
    assert loaded.settings.log.rate == 2.0
    assert loaded.origins.of("log.rate") == f"file {path}"
    # keys not overridden keep the file's values; untouched keys keep the defaults
    assert loaded.settings.log.when == "always" and loaded.settings.i2c.buses == [3]
    assert loaded.settings.log.disarm_grace == 1.0 and loaded.origins.of("log.disarm_grace") == ""


def test_nested_environment_variables(tmp_path: Path) -> None:
    env = {"COMPANION_MAVLINK__NAMED_VALUES__ENABLED": "true",
           "COMPANION_I2C__BUSES": "[1, 3, 4]", "COMPANION_LOG__MIN_FREE": "1GB",
           "COMPANION_LOAD_PLUGINS": "tmp117"}  # the registry's own variable is not a setting
    settings = load_config(environ=env).settings
    assert settings.mavlink.named_values.enabled is True
    assert settings.i2c.buses == [1, 3, 4]
    assert int(settings.log.min_free) == 1_000_000_000


def test_environment_sections_lists_tables_and_case() -> None:
    # a whole section as JSON, overridden by its own keys' variables; names in any case
    settings = load_config(environ={
        "COMPANION_MAVLINK": '{"baud": 57600, "named_values": {"rate_hz": 2}}',
        "COMPANION_MAVLINK__BAUD": "921600", "companion_mavlink__named_values__enabled": "1",
        "COMPANION_I2C__BUSES": "1, 3", "COMPANION_Log__Rate": "4"}).settings
    assert settings.mavlink.baud == 921600
    assert settings.mavlink.named_values.enabled and settings.mavlink.named_values.rate_hz == 2
    assert settings.i2c.buses == [1, 3] and settings.log.rate == 4.0
    # a field that is a list or a table takes either as JSON
    channels = "COMPANION_MAVLINK__NAMED_VALUES__CHANNELS"
    as_list = load_config(environ={channels: '["tmp117.temperature"]'}).settings
    assert as_list.mavlink.named_values.channels == ["tmp117.temperature"]
    as_table = load_config(environ={channels: '{"tmp117.temperature": "TEMP"}'}).settings
    assert as_table.mavlink.named_values.channels == {"tmp117.temperature": "TEMP"}
    devices = load_config(environ={
        "COMPANION_SENSORS__DEVICES": '[{"plugin": "tmp117", "address": "0x49"}]'}).settings
    assert devices.sensors.devices[0].plugin == "tmp117"
    assert devices.sensors.devices[0].address == 0x49


def test_environment_errors_name_the_variable() -> None:
    with pytest.raises(ConfigError) as raised:
        load_config(environ={"COMPANION_I2C__BUSES": "[1, 3"})
    (line,) = problems(raised)
    assert line.startswith("i2c.buses: not valid JSON (")
    assert "write a list as [1, 3] or 1,3" in line
    assert line.endswith("(got '[1, 3'; from environment COMPANION_I2C__BUSES)")
    with pytest.raises(ConfigError) as raised:
        load_config(environ={"COMPANION_LOG": '{"rate": 3'})
    assert problems(raised)[0].endswith("from environment COMPANION_LOG)")
    with pytest.raises(ConfigError) as raised:
        load_config(environ={"COMPANION_LOG__RAET": "5"})
    (line,) = problems(raised)
    assert line.startswith("log.raet: unknown setting") and "did you mean 'rate'?" in line
    assert line.endswith("from environment COMPANION_LOG__RAET)")


def test_the_service_process_loads_no_settings_library_asyncio_or_rich() -> None:
    # what `companion log` imports (up to its first row) keeps out what it does not use
    code = (
        "import sys\n"
        "from companion_core.cli import app\n"
        "from companion_core.config import load_config\n"
        "from companion_core.runner.build import build\n"
        "from companion_core.registry import load_registry\n"
        "load_config(environ={'COMPANION_LOG__RATE': '2'})\n"
        "heavy = ('pydantic_settings', 'dotenv', 'asyncio', 'ssl', 'rich')\n"
        "print('HEAVY', [m for m in heavy if m in sys.modules])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "TERM": "dumb"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "HEAVY []"


def test_file_lookup_order(tmp_path: Path) -> None:
    system = write(config_module.SYSTEM_CONFIG, "[log]\nrate = 1.0\n")
    user = write(tmp_path / "xdg" / "companion" / "companion.toml", "[log]\nrate = 2.0\n")
    named = write(tmp_path / "named.toml", "[log]\nrate = 3.0\n")
    explicit = write(tmp_path / "explicit.toml", "[log]\nrate = 4.0\n")
    env = {"XDG_CONFIG_HOME": str(tmp_path / "xdg")}
    assert find_config_file(explicit, {**env, "COMPANION_CONFIG": str(named)}) == explicit
    assert find_config_file(None, {**env, "COMPANION_CONFIG": str(named)}) == named
    assert find_config_file(None, env) == system
    system.unlink()
    assert find_config_file(None, env) == user
    user.unlink()
    assert find_config_file(None, env) is None


def test_a_missing_explicit_file_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as raised:
        load_config(tmp_path / "nope.toml", environ={})
    assert f"config file {tmp_path / 'nope.toml'} does not exist" in raised.value.text()
    assert "companion config init" in raised.value.text()


def test_bad_value_from_the_file_names_path_value_allowed_and_origin(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml", "[log]\nrate = -1\nwhen = 'sometimes'\n")
    with pytest.raises(ConfigError) as raised:
        load_config(path, environ={})
    assert problems(raised) == [
        f"log.rate: Input should be greater than or equal to 0.001 (got -1; from file {path})",
        f"log.when: Input should be 'armed' or 'always' (got 'sometimes'; from file {path})",
    ]


def test_bad_value_from_the_environment(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as raised:
        load_config(environ={"COMPANION_MAVLINK__BAUD": "57601"})
    (line,) = problems(raised)
    assert line.startswith("mavlink.baud: ")
    assert "57600" in line and "got '57601'" in line
    assert line.endswith("from environment COMPANION_MAVLINK__BAUD)")


def test_unknown_keys_are_errors_with_a_suggestion(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml", "[log]\nrat = 5\n[sensor]\nauto_detect = true\n")
    with pytest.raises(ConfigError) as raised:
        load_config(path, environ={})
    lines = problems(raised)
    assert any(line.startswith("log.rat: unknown setting") and "did you mean 'rate'?" in line
               for line in lines)
    assert any(line.startswith("sensor: unknown setting") and "'sensors'" in line
               for line in lines)


def test_toml_syntax_errors_name_the_file_and_line(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml", "[log]\nrate = \n")
    with pytest.raises(ConfigError) as raised:
        load_config(path, environ={})
    assert f"from file {path}" in raised.value.text() and "line 2" in raised.value.text()


def test_delimiter_and_bus_rules() -> None:
    with pytest.raises(ConfigError) as raised:
        load_config(overrides={"log.delimiter": "."}, environ={})
    assert "';' (the default), ',' or a tab" in raised.value.text()
    with pytest.raises(ConfigError) as raised:
        load_config(overrides={"i2c.buses": [1, 1]}, environ={})
    assert "must not repeat" in raised.value.text()


def test_addresses_in_hex_strings_and_sensor_entries() -> None:
    settings = load_config(environ={}, overrides={"sensors.devices": [
        {"plugin": "tmp117", "address": "0x49", "period": 2.0, "options": {"averaging": 32}},
    ]}).settings
    entry = settings.sensors.devices[0]
    assert entry.address == 0x49 and entry.period == 2.0 and entry.options == {"averaging": 32}


def test_unknown_plugins_list_the_installed_ones(registry) -> None:
    settings = load_config(environ={}, overrides={"sensors.devices": [{"plugin": "tmp118"}]})
    with pytest.raises(ConfigError) as raised:
        check_plugins(settings.settings, registry, settings.origins)
    (line,) = problems(raised)
    assert line.startswith("sensors.devices.0.plugin: no sensor plugin of that name is installed")
    assert "(installed: " + ", ".join(sorted(registry.sensors)) + ")" in line
    assert "did you mean 'tmp117'?" in line and "got 'tmp118'" in line


def test_plugin_names_in_the_file_match_in_any_case(registry) -> None:
    # the runner takes `TMP117` as the installed tmp117: the check must not reject it
    loaded = load_config(environ={}, overrides={"sensors.devices": [
        {"plugin": "TMP117", "address": 0x49}]})
    check_plugins(loaded.settings, registry, loaded.origins)
    loaded = load_config(environ={}, overrides={"sensors.devices": [
        {"plugin": "TMP117", "address": 0x50}]})
    with pytest.raises(ConfigError) as raised:
        check_plugins(loaded.settings, registry, loaded.origins)
    (line,) = problems(raised)
    assert line.startswith("sensors.devices.0.address: a TMP117 can only be at 0x48")


def test_plugin_options_addresses_and_buses_are_checked(registry) -> None:
    loaded = load_config(environ={}, overrides={"sensors.devices": [
        {"plugin": "tmp117", "options": {"averaging": 3}},
        {"plugin": "tmp117", "address": 0x50},
        {"plugin": "tmp117", "bus": 4},
    ]})
    with pytest.raises(ConfigError) as raised:
        check_plugins(loaded.settings, registry, loaded.origins)
    lines = problems(raised)
    assert lines[0].startswith("sensors.devices.0.options.averaging: ")
    assert "got 3" in lines[0]
    assert lines[1] == ("sensors.devices.1.address: a TMP117 can only be at 0x48, 0x49, 0x4a, "
                        "0x4b (got '0x50'; from override sensors.devices)")
    assert lines[2].startswith("sensors.devices.2.bus: not one of i2c.buses [1]")


def test_the_commented_default_file_reads_back_as_the_defaults(tmp_path: Path) -> None:
    from companion_core.cli.config import init_text

    text = init_text()
    assert "# Rows per second (Hz), 0.001 (a row every 1000 s) <= rate <= 100" in text
    assert "# [[sensors.devices]]" in text
    assert all(len(line) <= 100 for line in text.splitlines())
    path = write(tmp_path / "c.toml", text)
    assert load_config(path, environ={}).settings == load_config(environ={}).settings


def test_render_round_trips_a_changed_configuration() -> None:
    loaded = load_config(environ={}, overrides={
        "log.rate": 10.0, "i2c.buses": [1, 3], "mavlink.messages": {"ATTITUDE": 10.0},
        "sensors.devices": [{"plugin": "tmp117", "address": 0x49, "options": {"averaging": 1}}],
        "log.max_files": 100,
    })
    again = Settings.model_validate(tomllib.loads(render_toml(loaded.settings)))
    assert again == loaded.settings


# --- the commands -------------------------------------------------------------------------------


def test_config_init_writes_and_refuses_to_overwrite(tmp_path: Path) -> None:
    target = tmp_path / "new" / "companion.toml"
    runner = CliRunner()
    result = runner.invoke(app, ["config", "init", str(target)])
    assert result.exit_code == 0 and target.is_file()
    result = runner.invoke(app, ["config", "init", str(target)])
    assert result.exit_code == 2 and "already exists" in result.output
    assert runner.invoke(app, ["config", "init", str(target), "--force"]).exit_code == 0


def test_config_show_prints_values_and_their_origins(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml", "[log]\nrate = 2.0\n")
    result = CliRunner().invoke(app, ["config", "show", "--config", str(path)],
                                env={"COMPANION_LOG__WHEN": "always"})
    assert result.exit_code == 0, result.output
    assert f"rate = 2.0  # from file {path}" in result.output
    assert 'when = "always"  # from environment COMPANION_LOG__WHEN' in result.output
    result = CliRunner().invoke(app, ["config", "show", "--json"])
    assert '"rate": 5.0' in result.output


@pytest.mark.parametrize(("args", "env", "expected"), [
    (["--rate", "0"], {},
     "log.rate: Input should be greater than or equal to 0.001 (got 0.0; from flag --rate)"),
    (["--when", "never"], {}, "log.when: Input should be 'armed' or 'always'"),
    ([], {"COMPANION_LOG__FSYNC_INTERVAL": "-1"},
     "log.fsync_interval: Input should be greater than or equal to 0 (got '-1'; from "
     "environment COMPANION_LOG__FSYNC_INTERVAL)"),
    (["--frame", "boat"], {}, "mavlink.frame: Input should be 'rover', 'plane', 'copter' or "
                              "'custom' (got 'boat'; from flag --frame)"),
])
def test_companion_log_exits_2_naming_the_field(args, env, expected, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["log", "--log-dir", str(tmp_path), *args], env=env)
    assert result.exit_code == 2
    assert expected in " ".join(result.output.split())
    assert "Traceback" not in result.output


def test_companion_log_exits_2_for_a_bad_file(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml", "[[sensors.devices]]\nplugin = 'nosuch'\n")
    result = CliRunner().invoke(app, ["log", "--config", str(path)])
    assert result.exit_code == 2
    text = " ".join(result.output.split())
    assert "sensors.devices.0.plugin: no sensor plugin of that name is installed" in text
    assert f"from file {path}" in text and "Traceback" not in result.output


def test_companion_log_exits_1_when_the_log_directory_cannot_be_made(tmp_path: Path) -> None:
    blocker = write(tmp_path / "not-a-directory", "")
    result = CliRunner().invoke(app, ["log", "--duration", "0", "--log-dir",
                                      str(blocker / "logs")])
    assert result.exit_code == 1
    text = " ".join(result.output.split())
    assert f"cannot create the log directory {blocker / 'logs'}" in text
    assert "set log.directory (or --log-dir)" in text
