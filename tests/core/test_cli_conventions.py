"""The conventions every `companion` command follows (companion_core.cli.common): one-line
errors, exit statuses (130 for Ctrl-C), -h, --version, completion, renamed options kept as
hidden aliases, sensor names whatever their case without typo install advice."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion_core import PLUGIN_API_VERSION, __version__
from companion_core.cli import app, common

COMPANION = str(Path(sys.executable).with_name("companion"))
runner = CliRunner()


@pytest.fixture(autouse=True)
def no_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("COMPANION_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setattr("companion_core.config.SYSTEM_CONFIG", tmp_path / "none.toml")


def user_env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("COMPANION_")}
    env.update(XDG_CONFIG_HOME=str(tmp_path / "config"), COLUMNS="200")
    return env


# --- errors -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("args", "says", "command"), [
    (["read"], "missing argument", "companion read"),
    (["probe", "--bogus"], "no such option: --bogus", "companion probe"),
    (["read", "tmp117", "--bus", "x"], "'--bus'", "companion read"),
    (["nosuch"], "no such command 'nosuch'", "companion"),
    (["logs", "show"], "missing argument", "companion logs show"),
    (["logs", "plot", "1", "--by", "sideways"], "'--by'", "companion logs plot"),
    (["service", "status", "--name"], "'--name' requires an argument", "companion service status"),
])
def test_a_bad_command_line_is_one_line_naming_the_help(args: list[str], says: str,
                                                       command: str) -> None:
    result = runner.invoke(app, args, env={"COLUMNS": "80"})
    assert result.exit_code == 2, result.output
    (line,) = result.stderr.splitlines()
    assert line.startswith("error: ") and says in line, line
    assert line.endswith(f"(see `{command} --help`)"), line
    assert "╭" not in result.output and result.stdout == ""


def test_a_group_without_a_command_shows_its_help() -> None:
    result = runner.invoke(app, ["logs"])
    assert "list" in result.output and "export" in result.output
    assert "error:" not in result.output


def test_multi_line_messages_are_joined_into_one() -> None:
    assert common.one_line("invalid configuration:\n  log.rate: bad\n  log.when: bad") == (
        "invalid configuration: log.rate: bad; log.when: bad")
    assert common.one_line("a\n\n  b") == "a; b"


def test_configuration_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[log]\nrate = -1\nwhen = "sometimes"\n')
    result = runner.invoke(app, ["log", "--config", str(bad)])
    assert result.exit_code == 2
    (line,) = result.stderr.splitlines()
    assert line.startswith("error: invalid configuration: log.rate: ")
    assert "log.when: " in line and str(bad) in line


def test_config_given_a_directory_says_it_is_one(tmp_path: Path) -> None:
    for args in (["log", "--config", str(tmp_path)], ["config", "show", "--config", str(tmp_path)],
                 ["probe", "--config", str(tmp_path)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, args
        (line,) = result.stderr.splitlines()
        assert f"{tmp_path} is a directory, not a configuration file" in line
        assert str(tmp_path / "companion.toml") in line and "does not exist" not in line


def test_a_log_directory_that_is_a_file_says_so(tmp_path: Path) -> None:
    target = tmp_path / "a-file"
    target.write_text("not a directory")
    result = subprocess.run([COMPANION, "log", "--sim", "--log-dir", str(target), "--duration",
                             "1"], capture_output=True, text=True, timeout=60,
                            env=user_env(tmp_path))
    assert result.returncode == 1
    errors = [x for x in result.stderr.splitlines() if x.startswith("error:")]
    assert errors == [f"error: the log directory {target} is a file, not a directory: set "
                      "log.directory (or --log-dir) to a directory (it is created if missing)"]
    assert "File exists" not in result.stderr and target.read_text() == "not a directory"


# --- help, version, completion ------------------------------------------------------------------


@pytest.mark.parametrize("args", [["-h"], ["--help"], ["probe", "-h"], ["logs", "plot", "-h"],
                                  ["service", "status", "-h"]])
def test_h_is_help(args: list[str]) -> None:
    result = runner.invoke(app, args, env={"COLUMNS": "200"})
    assert result.exit_code == 0 and "Usage: companion" in result.stdout


@pytest.mark.parametrize("flag", ["--version", "-V"])
def test_version_flag(flag: str) -> None:
    result = runner.invoke(app, [flag])
    assert result.exit_code == 0
    assert result.stdout == f"companion-core {__version__} (plugin API {PLUGIN_API_VERSION})\n"


def test_version_json() -> None:
    result = runner.invoke(app, ["version", "--json"])
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert doc["schema"] == 1 and doc["distribution"] == "companion-core"
    assert (doc["version"], doc["plugin_api"]) == (__version__, PLUGIN_API_VERSION)
    assert doc["python"].count(".") == 2 and doc["machine"]


def test_shell_completion_completes_commands_and_options(tmp_path: Path) -> None:
    env = {**user_env(tmp_path), "_COMPANION_COMPLETE": "complete_bash"}
    commands = subprocess.run([COMPANION], capture_output=True, text=True, timeout=30,
                              env={**env, "COMP_WORDS": "companion lo", "COMP_CWORD": "1"})
    assert commands.stdout.split() == ["log", "logs"]
    options = subprocess.run([COMPANION], capture_output=True, text=True, timeout=30,
                             env={**env, "COMP_WORDS": "companion probe --no-", "COMP_CWORD": "2"})
    assert options.stdout.split() == ["--no-i2c", "--no-mavlink"]
    # for the shell it runs in (detected from the parent process, whatever started the suite;
    # the second command keeps bash from replacing itself with companion)
    script = subprocess.run(["bash", "-c", f"{COMPANION} --show-completion; exit $?"],
                            capture_output=True, text=True, timeout=30, env=user_env(tmp_path))
    assert script.returncode == 0, script.stderr
    assert "complete -o default -F _companion_completion companion" in script.stdout


# --- renamed options ----------------------------------------------------------------------------


def test_old_option_names_still_work_but_are_not_shown(tmp_path: Path) -> None:
    (tmp_path / "logs").mkdir()
    new = runner.invoke(app, ["logs", "list", "--log-dir", str(tmp_path / "logs"), "--json"])
    for old in (["--dir", str(tmp_path / "logs")], [f"--dir={tmp_path / 'logs'}"]):
        result = runner.invoke(app, ["logs", "list", *old, "--json"])
        assert result.exit_code == new.exit_code == 0 and result.stdout == new.stdout
    both = runner.invoke(app, ["probe", "--mavlink", "udpin:0.0.0.0:14550", "--no-mavlink"])
    assert both.exit_code == 2 and "--connection and --no-mavlink exclude each other" in both.stderr
    schedule = runner.invoke(app, ["sim-vehicle", "--armed-schedule", "bogus"])
    assert schedule.exit_code == 2 and "bogus" in schedule.stderr
    for args, old in ((["logs", "list"], "--dir"), (["probe"], "--mavlink"),
                      (["sim-vehicle"], "--armed-schedule")):
        shown = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "200"}).stdout
        assert old not in shown.replace("--log-dir", "")


def test_aliases_are_rewritten_only_for_their_command_and_before_a_double_dash() -> None:
    from typer.main import get_command

    root = get_command(app)
    assert common.rewrite_aliases(root, ["logs", "show", "1", "--dir", "d"]) == [
        "logs", "show", "1", "--log-dir", "d"]
    assert common.rewrite_aliases(root, ["plugin", "new", "x", "--dir", "d"]) == [
        "plugin", "new", "x", "--dir", "d"]  # its own --dir: the folder to create in
    assert common.rewrite_aliases(root, ["probe", "--", "--mavlink"]) == [
        "probe", "--", "--mavlink"]
    assert common.rewrite_aliases(root, ["nosuch", "--dir"]) == ["nosuch", "--dir"]


# --- sensor names -------------------------------------------------------------------------------


def test_sensor_names_match_any_case_and_typos_get_a_suggestion_not_install_advice() -> None:
    typo = runner.invoke(app, ["read", "tmp116", "--sim"])
    assert typo.exit_code == 2
    (line,) = typo.stderr.splitlines()
    assert "did you mean 'tmp117'?" in line and "pip" not in line
    upper = runner.invoke(app, ["read", "TMP117", "--sim", "--count", "1", "--interval", "0",
                                "--set", "conversion_cycle=0.125", "--json"])
    assert upper.exit_code == 0, upper.output
    assert json.loads(upper.stdout)["sensor"] == "tmp117"


def test_read_prints_utc_times_as_the_csv_does() -> None:
    result = runner.invoke(app, ["read", "tmp117", "--sim", "--count", "2", "--interval", "0",
                                 "--set", "conversion_cycle=0.125"])
    assert result.exit_code == 0, result.output
    for line in result.stdout.splitlines():
        stamp = line.split()[0]
        assert stamp.endswith("Z") and "+00:00" not in stamp and len(stamp) == 24, stamp
    doc = runner.invoke(app, ["read", "tmp117", "--sim", "--count", "1", "--interval", "0",
                              "--set", "conversion_cycle=0.125", "--json"])
    assert json.loads(doc.stdout)["utc"].endswith("Z")


# --- Ctrl-C: 130 --------------------------------------------------------------------------------


def default_ctrl_c() -> None:
    """In the child before it runs: SIGINT as a shell's foreground job gets it (a suite started
    as a background job passes SIGINT on ignored, and Python then installs no handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interrupt_when(process: subprocess.Popen[str], ready: object, timeout: float = 30.0) -> None:
    """SIGINT once ``ready()`` holds (polled), as Ctrl-C in a shell sends it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not ready() and process.poll() is None:  # type: ignore[operator]
        time.sleep(0.1)
    assert process.poll() is None, process.communicate()
    process.send_signal(signal.SIGINT)


def test_ctrl_c_exits_130_for_read_and_sim_vehicle(tmp_path: Path) -> None:
    for args, marker in ((["read", "tmp117", "--sim", "--count", "0", "--interval", "0"], "degC"),
                         (["sim-vehicle", "--quiet"], "connect with:")):
        out = tmp_path / f"{args[0]}.out"
        with out.open("w") as handle:
            process = subprocess.Popen([COMPANION, *args], stdout=handle, stderr=subprocess.PIPE,
                                       text=True, env=user_env(tmp_path),
                                       preexec_fn=default_ctrl_c)
            try:
                interrupt_when(process, lambda out=out, marker=marker: marker in out.read_text())
                _, stderr = process.communicate(timeout=20)
            finally:
                process.kill()  # nothing left running when the test fails
        assert process.returncode == 130, stderr
        assert "Traceback" not in stderr


def test_sim_vehicle_stops_on_sigterm_with_status_0_and_removes_its_pty_folder(
        tmp_path: Path) -> None:
    out = tmp_path / "sim.out"
    with out.open("w") as handle:
        process = subprocess.Popen([COMPANION, "sim-vehicle", "--quiet"], stdout=handle,
                                   stderr=subprocess.PIPE, text=True, env=user_env(tmp_path))
        deadline = time.monotonic() + 20
        while "connect with:" not in out.read_text() and time.monotonic() < deadline:
            assert process.poll() is None, process.stderr.read() if process.stderr else ""
            time.sleep(0.05)
        device = Path(out.read_text().split(" on ", 1)[1].split(" at ", 1)[0])
        assert device.is_symlink()
        process.terminate()
        _, stderr = process.communicate(timeout=20)
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert not device.parent.exists()


def test_ctrl_c_closes_the_log_then_exits_130_naming_where_the_files_are(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    process = subprocess.Popen(
        [COMPANION, "log", "--sim", "--sim-schedule", "armed", "--rate", "10", "--log-dir",
         str(logs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=user_env(tmp_path))
    interrupt_when(process, lambda: any(logs.glob("*.csv")))
    _, stderr = process.communicate(timeout=20)
    assert process.returncode == 130, stderr
    (path,) = logs.glob("*.csv")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["finished"] and meta["ended"]["reason"] == "stopped"
    last = stderr.strip().splitlines()[-2:]
    assert f"1 file written this run in {logs}: {path.name}" in last[0]
    assert f"companion logs list --log-dir {logs}" in last[1]
