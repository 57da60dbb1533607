"""Every `companion` command shown in README.md, docs/ and the plugins' READMEs runs as written.

The commands are read out of the Markdown (documented.py), so a command added to the docs must
be classified below or this test fails; an entry nothing matches fails too. Each runs as the
real `companion` of this environment, in a home of its own with a configuration file
(``COMPANION_CONFIG``) whose log directory holds one recorded simulated flight:

* ``run``: exit status 0;
* ``hardware``: needs a Pi's bus or an autopilot, absent here: the documented status and the
  hint that names the fix;
* ``until``: a command that runs until stopped: it is stopped (SIGTERM, or Ctrl-C's SIGINT)
  once it shows it works, and exits with the documented status;
* ``system``: changes the system (writes /etc, runs systemctl): run in this process with
  systemctl recorded, the unit directory and the system configuration path in a temporary
  folder;
* ``network``: needs a server on the network (an MQTT broker): every option it is written with
  exists in the command's help (the plugin's own tests run it against a real broker).

Blocks marked ``<!-- NAME: ... as written -->`` (the install, the plugin guide's first steps)
are run whole by tests/packaging/test_distributions.py.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import glob
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import documented
import pytest
from typer.testing import CliRunner

from companion_core.cli import app
from companion_core.cli import config as config_cli
from companion_core.cli import service as service_cli

COMPANION = str(Path(sys.executable).with_name("companion"))


@dataclasses.dataclass(frozen=True)
class Expect:
    pattern: str  # a regular expression the whole normalized command matches
    kind: str  # run, hardware, until, system
    status: int = 0
    says: tuple[str, ...] = ()  # on stderr (stdout for `run`)
    ready: str = ""  # until: a file glob under the log directory, or text on stdout
    stop: int = signal.SIGTERM
    files: tuple[str, ...] = ()  # made in its working directory first: a recorded .tlog, or
    # the home's configuration file (companion.toml)


BUS_1 = ("I2C bus 1 does not exist", "dtparam=i2c_arm=on")
BUS_3 = ("I2C bus 3 does not exist", "dtoverlay=i2c-gpio,bus=3")
NO_BUS = ("no I2C bus is present", "dtparam=i2c_arm=on")

EXPECTED = [
    Expect(r"companion plugins( --json)?", "run", says=("tmp117",)),
    Expect(r"companion read (tmp117|bme280) --sim", "run", says=("temperature=",)),
    Expect(r"companion probe --sim", "run", says=("TMP117", "ARDUPILOTMEGA")),
    Expect(r"companion logs list", "run", says=("1 log in",)),
    Expect(r"companion logs show 1", "run", says=("sensor faults: none",)),
    Expect(r"companion logs plot 1 .*", "run", says=("wrote ", "flight.png")),
    Expect(r"companion logs export 1 --format parquet", "run", says=(".parquet",)),
    Expect(r"companion config show( --json)?", "run", says=("log",)),
    Expect(r"companion config init my-vehicle\.toml --force", "run", says=("my-vehicle.toml",)),
    Expect(r"companion plugin new vl53l1x .*", "run", says=("companion-plugin-vl53l1x",)),
    Expect(r"companion (version|--version)( --json)?", "run", says=("0.",)),
    Expect(r"companion service install --print", "run", says=("ExecStart=",)),
    Expect(r"companion probe", "hardware", 3, NO_BUS),
    Expect(r"companion probe --bus 1 --bus 3", "hardware", 3, (*BUS_1, *BUS_3)),
    Expect(r"companion probe --bus 3 --no-mavlink", "hardware", 3, BUS_3),
    Expect(r"companion probe --no-mavlink --json", "hardware", 3, ()),
    Expect(r"companion probe --connection /dev/ttyACM0( --baud 115200| --no-i2c)", "hardware", 3,
           ("serial device /dev/ttyACM0 does not exist",)),
    Expect(r"companion probe --connection /dev/serial0( --no-i2c)?", "hardware", 3,
           ("serial device /dev/serial0 does not exist", "enable_uart=1")),
    Expect(r"companion read tmp117( --bus 1)?", "hardware", 3, BUS_1),
    Expect(r"companion read tmp117 --bus 3( .*)?", "hardware", 3, BUS_3),
    Expect(r"companion read scd4x .*", "hardware", 3, BUS_1),
    Expect(r"companion read ccs811 --baseline", "hardware", 3, BUS_1),
    Expect(r"companion service status", "hardware", 1, ()),
    Expect(r"companion log( --connection /dev/\S+ .*)?", "until", ready="*.csv"),
    Expect(r"companion log --connection flight\.tlog .*", "until", ready="*.csv",
           files=("flight.tlog",)),
    Expect(r"companion log --sim-sensors --connection /dev/ttyACM0", "until",
           ready="logs/sim/*.csv"),
    Expect(r"companion log --sim-vehicle", "until", ready="logs/sim/*.csv"),
    Expect(r"companion convert FLIGHT\.tlog --log-dir csv/", "run", says=("FLIGHT.tlog: ",),
           files=("FLIGHT.tlog",)),
    Expect(r"companion convert 2024-\*\.tlog --log-dir csv/ .*--json", "run",
           says=('"conversions"',), files=("2024-06-01.tlog", "2024-06-02.tlog",
                                             "companion.toml")),
    Expect(r"companion log --sim --duration \d+", "until", ready="*.csv"),
    Expect(r"companion log --sim .*--log-dir trial.*", "until", ready="trial/*.csv"),
    Expect(r"companion sim-vehicle( .*)?", "until", 130, ready="connect with:",
           stop=signal.SIGINT),
    Expect(r"companion service install --enable", "system"),
    Expect(r"companion service install --web .*--password-file /etc/companion/web-password "
           r"--enable", "system"),
    Expect(r"companion web", "until", ready="Started server process"),  # signals handled
    Expect(r"companion web --host 0\.0\.0\.0 --password-file /etc/companion/web-password",
           "hardware", 2, ("cannot read the password file /etc/companion/web-password",)),
    Expect(r"companion service uninstall", "system"),
    Expect(r"companion config init", "system"),
    Expect(r"companion fleet mirror .*", "network"),
]


def normalized(command: str) -> str:
    """``sudo /opt/companion/venv/bin/companion x`` -> ``companion x``."""
    return re.sub(r"^(sudo )?(\S*/)?companion", "companion", command)


def expectation(command: str) -> Expect:
    found = [e for e in EXPECTED if re.fullmatch(e.pattern, normalized(command))]
    assert len(found) == 1, (
        f"`{command}` matches {len(found)} entries of EXPECTED in {__file__}: classify it "
        "(run, hardware, until, system or network) once")
    return found[0]


COMMANDS = documented.companion_commands()


def test_every_documented_command_is_classified_and_every_entry_is_used() -> None:
    assert len(COMMANDS) > 40
    used = {expectation(c).pattern for _, c in COMMANDS}
    assert used == {e.pattern for e in EXPECTED}


# --- the environment ------------------------------------------------------------------------------


@dataclasses.dataclass
class Home:
    root: Path
    config: Path
    logs: Path

    def env(self, **extra: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("COMPANION_")}
        env.update({"HOME": str(self.root), "XDG_CONFIG_HOME": str(self.root / ".config"),
                    "XDG_DATA_HOME": str(self.root / ".local" / "share"),
                    "COMPANION_CONFIG": str(self.config), "COLUMNS": "160", **extra})
        return env

    def workdir(self, name: str) -> Path:
        path = self.root / "work" / re.sub(r"\W+", "_", name)[:60]
        path.mkdir(parents=True, exist_ok=True)
        for file in expectation(name).files if name.startswith(("companion", "sudo")) else ():
            source = self.config if file == "companion.toml" else self.root / "recorded.tlog"
            shutil.copyfile(source, path / file)
        return path


@pytest.fixture(scope="module")
def home(tmp_path_factory: pytest.TempPathFactory) -> Home:
    root = tmp_path_factory.mktemp("documented")
    logs = root / "logs"
    config = root / "companion.toml"
    config.write_text(f'[log]\ndirectory = "{logs}"\n')
    made = Home(root, config, logs)
    # one recorded flight for `companion logs ...`: every emulated chip, the simulated autopilot
    # (in the configured directory itself, not its sim/ folder, so the commands find it there)
    recorded = subprocess.run(
        [COMPANION, "log", "--sim", "--sim-schedule", "armed", "--duration", "7", "--rate", "5",
         "--log-dir", str(logs)],
        capture_output=True, text=True, timeout=90, env=made.env(), cwd=root)
    assert recorded.returncode == 0, recorded.stderr
    assert len(list(logs.glob("*.csv"))) == 1
    # one telemetry log for `companion convert` and the replay: a synthetic flight that arms
    tlog = subprocess.run(
        [COMPANION, "sim-vehicle", "--record", str(root / "recorded.tlog"), "--seconds", "30",
         "--quiet"], capture_output=True, text=True, timeout=90, env=made.env(), cwd=root)
    assert tlog.returncode == 0, tlog.stderr
    return made


def default_ctrl_c() -> None:
    """In the child before it runs: SIGINT as a shell's foreground job gets it (a suite started
    as a background job passes SIGINT on ignored, and Python then installs no handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_until(command: str, home: Home) -> tuple[str, Expect, int, str, str]:
    """Start the command as its own process; once it is ready, send ``expect.stop``."""
    expect = expectation(command)
    argv = [COMPANION, *shlex.split(normalized(command))[1:]]
    cwd = home.workdir(command)
    logs = cwd / "logs"
    out, err = cwd / "stdout.txt", cwd / "stderr.txt"
    with out.open("w") as handle, err.open("w") as errors:
        process = subprocess.Popen(argv, stdout=handle, stderr=errors, text=True,
                                   cwd=cwd, env=home.env(COMPANION_LOG__DIRECTORY=str(logs)),
                                   preexec_fn=default_ctrl_c)
        ready: Callable[[], bool]
        if "*" in expect.ready:
            ready = lambda: any((cwd if "/" in expect.ready else logs).glob(expect.ready))  # noqa: E731
        else:  # a line it prints, on stdout or in its log (stderr)
            ready = lambda: expect.ready in out.read_text() + err.read_text()  # noqa: E731
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and process.poll() is None and not ready():
            time.sleep(0.2)
        try:
            if process.poll() is None:
                process.send_signal(expect.stop)
            process.wait(timeout=30)
        finally:
            process.kill()  # nothing left running when it did not stop
    return command, expect, process.returncode, out.read_text(), err.read_text()


def run_here(command: str, home: Home, monkeypatch: pytest.MonkeyPatch
             ) -> tuple[str, Expect, int, str, str]:
    """Run the command line in this process (the same entry point as the script), in a
    working directory of its own."""
    expect = expectation(command)
    monkeypatch.chdir(home.workdir(command))
    env = {k: None for k in os.environ if k.startswith("COMPANION_")}
    words = [hit for word in shlex.split(normalized(command))[1:]
             for hit in (sorted(glob.glob(word)) or [word] if "*" in word else [word])]  # as sh
    result = CliRunner().invoke(app, words, env={
        **env, **{k: v for k, v in home.env().items() if k.startswith(("COMPANION_", "XDG_"))}})
    return command, expect, result.exit_code, result.stdout, result.stderr


def check(results: list[tuple[str, Expect, int, str, str]]) -> list[str]:
    failures = []
    for command, expect, status, stdout, stderr in results:
        problems = []
        if status != expect.status:
            problems.append(f"exit status {status}, documented {expect.status}")
        where = stdout if expect.kind == "run" else stderr
        problems += [f"no {text!r}" for text in expect.says if text not in where]
        if "Traceback" in stderr:
            problems.append("a traceback")
        errors = [x for x in stderr.splitlines() if x.startswith("error:")]
        if expect.kind == "hardware" and len(errors) > 2:
            problems.append(f"{len(errors)} error lines")
        if expect.kind in ("run", "until") and errors:
            problems.append(f"errors: {errors}")
        if problems:
            failures.append(f"`{command}`: {'; '.join(problems)}\n{stdout[-800:]}\n"
                            f"{stderr[-800:]}")
    return failures


def test_every_documented_command_runs_as_written(home: Home,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    commands = sorted({c for _, c in COMMANDS if expectation(c).kind != "network"})
    long_running = [c for c in commands if expectation(c).kind == "until"]
    here = [c for c in commands if expectation(c).kind in ("run", "hardware")]
    # the long-running ones as processes (signals, real exit statuses), meanwhile the others
    with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
        started = [pool.submit(run_until, c, home) for c in long_running]
        results = [run_here(c, home, monkeypatch) for c in here]
        results += [future.result() for future in started]
    assert check(results) == []


def test_the_json_of_documented_hardware_commands_is_still_a_document(home: Home) -> None:
    result = subprocess.run([COMPANION, "probe", "--no-mavlink", "--json"], capture_output=True,
                            text=True, timeout=60, env=home.env(), cwd=home.workdir("json"))
    doc = json.loads(result.stdout)
    assert result.returncode == doc["exit_status"] == 3
    assert "no I2C bus is present" in doc["i2c"][0]["error"]


# --- the commands that change the system -------------------------------------------------------


class Systemctl:
    def __init__(self) -> None:
        self.calls: list[list[str]] = []

    def __call__(self, argv: list[str]) -> subprocess.CompletedProcess[str]:
        self.calls.append(argv)
        return subprocess.CompletedProcess(argv, 0, "", "")


def test_documented_system_commands_do_what_they_say(home: Home, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    system = [c for _, c in COMMANDS if expectation(c).kind == "system"]
    recorder = Systemctl()
    monkeypatch.setattr(service_cli, "run_command", recorder)
    monkeypatch.setattr(service_cli, "group_exists", lambda name: True)
    monkeypatch.setattr(config_cli.os, "geteuid", lambda: 0)  # as with sudo
    for key, value in home.env().items():
        monkeypatch.setenv(key, value)
    hooks = {"service": ["--unit-dir", str(tmp_path / "units")]}  # the hidden test hook
    runner = CliRunner()
    # install before uninstall, as the documentation orders them
    for number, command in enumerate(sorted(set(system), key=lambda c: "uninstall" in c)):
        words = shlex.split(normalized(command))[1:]
        if "--password-file" in words:  # the documented /etc/companion/web-password, made here
            password = tmp_path / f"etc{number}" / "web-password"
            password.parent.mkdir(parents=True, exist_ok=True)
            password.write_text("a-long-enough-secret\n")
            words[words.index("--password-file") + 1] = str(password)
        config_file = tmp_path / f"etc{number}" / "companion.toml"  # a new /etc for each
        monkeypatch.setattr(config_cli, "SYSTEM_CONFIG", config_file)
        result = runner.invoke(app, [*words, *hooks.get(words[0], [])])
        assert result.exit_code == 0, (command, result.output)
        if words[:2] == ["config", "init"]:
            assert config_file.is_file() and "[log]" in config_file.read_text()
        if words[:2] == ["service", "install"]:
            unit = "companion-web.service" if "--web" in words else "companion.service"
            assert (tmp_path / "units" / unit).is_file()
            assert ["systemctl", "enable", "--now", unit] in recorder.calls
        if words[:2] == ["service", "uninstall"]:
            assert not (tmp_path / "units" / "companion.service").exists()
            assert ["systemctl", "disable", "--now", "companion.service"] in recorder.calls


def test_documented_outputs_are_what_the_commands_print(home: Home) -> None:
    """The sample `read` line of docs/cli.md has the shape the command prints."""
    result = subprocess.run([COMPANION, "read", "tmp117", "--sim", "--count", "1"],
                            capture_output=True, text=True, timeout=60, env=home.env())
    printed = result.stdout.splitlines()[0]
    guide = (documented.ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    shown = re.search(r"^(\d{4}-\d\d-\d\dT[\d:.]+Z  temperature=[\d.]+ degC)$", guide,
                      flags=re.MULTILINE)
    assert shown is not None
    shape = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z  temperature=-?[\d.]+ degC$")
    assert shape.match(shown.group(1)) and shape.match(printed), printed



def test_documented_network_commands_are_written_with_options_that_exist(home: Home) -> None:
    for command in sorted({c for _, c in COMMANDS if expectation(c).kind == "network"}):
        words = shlex.split(normalized(command))[1:]
        path = [w for w in words if not w.startswith("-")][:2]
        shown = subprocess.run([COMPANION, *path, "--help"], capture_output=True, text=True,
                               timeout=60, env=home.env(COLUMNS="300"))
        assert shown.returncode == 0, (command, shown.stderr)
        for option in (w.split("=")[0] for w in words if w.startswith("--")):
            assert option in shown.stdout, (command, option)
