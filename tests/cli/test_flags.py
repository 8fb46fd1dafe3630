"""The command line as people know it from other tools: exit 2 on every usage error, no
abbreviations, strict lists, plain help with a description everywhere, --config for zenoh's
JSON5 and --settings for sct's TOML, shell completion."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sensorimotor.cli.busargs import add_bus_arguments, settings_from_args
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.main import build_parser, main, subparsers
from sensorimotor.cli.runargs import parse_histories
from sensorimotor.services.bus import BusError
from tests.ports import free_port
from tests.waiting import CEILING_S


def test_bare_sct_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    err = capsys.readouterr().err
    assert "usage: sct" in err and "give a COMMAND" in err


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "pusher", "--step", "3"],  # --steps
        ["monitor", "--lo", "x.db"],  # --log / --loop
        ["replay", "--ver"],
        ["experiment", "fig6", "--quic", "--out", "x"],
        ["nosuch"],
        ["sim"],
        ["log"],
        ["tail", "--count", "x"],
    ],
)
def test_usage_errors_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_every_command_has_a_plain_description() -> None:
    commands = dict(subparsers(build_parser()))
    assert {"sct sim pusher", "sct sim arena", "sct tail", "sct ev3 check"} <= set(commands)
    for name, parser in commands.items():
        assert parser.description, name
        text = parser.format_help()
        assert text.startswith(f"usage: {name}"), name
        assert "``" not in text and ":class:" not in text and ":mod:" not in text, name
        assert parser.allow_abbrev is False, name


def test_sim_pusher_help_names_itself(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["sim", "pusher", "--help"])
    out = capsys.readouterr().out
    assert out.startswith("usage: sct sim pusher")
    assert "pusher of section III-B" in out


def test_lists_are_parsed_strictly() -> None:
    assert parse_histories("1,2,3") == (1, 2, 3) and parse_histories(" 3, 1") == (3, 1)
    for bad in ("1,,2", "1,2,", ",1", "", "0,1", "1,1", "1,x", "-1", "1.5"):
        with pytest.raises(UsageError, match="--history"):
            parse_histories(bad)


def bus_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(allow_abbrev=False)
    add_bus_arguments(parser)
    return parser


def test_config_is_a_zenoh_json5_file(tmp_path: Path) -> None:
    port = free_port()
    conf = tmp_path / "zenoh.json5"
    conf.write_text(
        "{\n  // as zenoh's own tools take it\n  mode: 'peer',\n"
        f"  listen: {{ endpoints: ['tcp/127.0.0.1:{port}'] }},\n"
        "  scouting: { multicast: { enabled: false } },\n}\n"
    )
    settings = settings_from_args(bus_parser().parse_args(["--config", str(conf)]))
    assert settings.zenoh_config == conf
    assert f"127.0.0.1:{port}" in settings.config().get_json("listen/endpoints")


def test_sct_toml_goes_with_settings_and_is_told_apart(tmp_path: Path) -> None:
    toml = tmp_path / "sct.toml"
    toml.write_text('[bus]\nconnect = ["tcp/127.0.0.1:7000"]\n')
    with pytest.raises(BusError, match=r"sct TOML settings file; .*--settings"):
        settings_from_args(bus_parser().parse_args(["--config", str(toml)]))
    settings = settings_from_args(bus_parser().parse_args(["--settings", str(toml)]))
    assert settings.connect == ("tcp/127.0.0.1:7000",)
    json5 = tmp_path / "z.json5"
    json5.write_text("{ mode: 'peer' }\n")
    with pytest.raises(BusError, match="a zenoh JSON5 config goes with --config"):
        settings_from_args(bus_parser().parse_args(["--settings", str(json5)]))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "[service]\ndb = 'x.db'\n",
            r"unknown table\(s\) or key\(s\) \[service\]; allowed: \[bus\]",
        ),
        ("port = 1\n", r"\[port\]"),
        ("[bus]\nport = 1\n", "unknown .bus. setting.s. port; allowed: mode, listen"),
        ("[bus]\nlisten = 'tcp/127.0.0.1:1'\nconnect = [1]\n", "connect = .1.; allowed: a list"),
        ("[bus]\nmode = 3\n", "mode = 3"),
    ],
)
def test_every_table_and_key_is_used_or_refused(tmp_path: Path, text: str, match: str) -> None:
    toml = tmp_path / "sct.toml"
    toml.write_text(text)
    with pytest.raises(BusError, match=match):
        settings_from_args(bus_parser().parse_args(["--settings", str(toml)]))


def test_a_refused_settings_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = tmp_path / "sct.toml"
    toml.write_text("[service]\n")
    assert main(["tail", "--settings", str(toml), "--count", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[service]" in err


def test_serve_says_where_it_listens_and_its_log(tmp_path: Path) -> None:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sensorimotor.cli.main", "serve", "--db", "s.db",
         "--listen", f"tcp/127.0.0.1:{port}"],
        cwd=tmp_path, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        lines = []
        for line in proc.stderr:
            lines.append(line)
            if "listening on" in line:
                break
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=CEILING_S)
    finally:
        proc.kill()
    (up,) = [line for line in lines if "listening on" in line]
    assert f"tcp/127.0.0.1:{port}" in up and "zenoh peer" in up and "s.db" in up
    assert proc.returncode == 130  # Ctrl-C; SIGTERM stops it with 0 (test_processes)


def test_shell_completion(tmp_path: Path) -> None:
    pytest.importorskip("argcomplete")
    script = subprocess.run(
        [sys.executable, "-m", "sensorimotor.cli.main", "completion", "bash"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    assert "complete" in script and "sct" in script
    out = tmp_path / "words"
    env = {
        **os.environ,
        "_ARGCOMPLETE": "1",
        "COMP_LINE": "sct monitor --lo",
        "COMP_POINT": "16",
        "_ARGCOMPLETE_STDOUT_FILENAME": str(out),
    }
    subprocess.run([sys.executable, "-m", "sensorimotor.cli.main"], env=env, check=True)
    words = out.read_text().replace("\x0b", " ").split()
    assert set(words) == {"--log", "--loop"}


def test_help_fits_80_columns_in_plain_text(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    parser = build_parser()
    for name, child in [("sct", parser), *subparsers(parser)]:
        text = child.format_help()
        assert all(len(line) <= 80 for line in text.splitlines()), name
        assert "`" not in text, name


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["demo", "--bogus"], "sct demo"),
        (["sim", "pusher", "--step", "3"], "sct sim pusher"),
        (["experiment", "fig3", "--quick"], "sct experiment fig3"),
        (["replay", "--history"], "sct replay"),
    ],
)
def test_a_usage_error_is_one_line_naming_the_command(
    argv: list[str], command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert err.startswith(f"{command}: error: ") and f"see {command} --help" in err
