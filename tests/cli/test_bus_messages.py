"""What the commands say about the bus is true: the mode and endpoints ``sct serve`` really
has, a TLS failure named as one (not as a refused password), the help's mode defaults, and
zenoh's tools' short flags (``-c`` for ``--config``)."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest

from sensorimotor.cli.main import build_parser, main
from sensorimotor.services.bus import BusError, BusSettings, open_session
from tests.cli.test_interrupt import free_port
from tests.cli.test_interrupt_worlds import SCT, _lines_until


def test_serve_says_the_mode_of_its_zenoh_config_and_the_endpoint_listen_adds(
    tmp_path: Path,
) -> None:
    conf = tmp_path / "router.json5"
    conf.write_text('{ mode: "router", scouting: { multicast: { enabled: false } } }')
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [*SCT, "serve", "--db", str(tmp_path / "s.db"), "-c", str(conf), "--listen", endpoint],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    try:
        up = _lines_until(proc, " up: zenoh ")[-1]
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    assert f"zenoh router listening on {endpoint} (zenoh config {conf})" in up, up
    assert "peer" not in up


def test_a_tls_failure_is_named_as_one_not_as_a_refused_password(tmp_path: Path) -> None:
    from tests.services.test_lockdown import make_certificates

    ca, cert, key = make_certificates(tmp_path)  # skips without openssl
    port = free_port()
    listen = {
        "transport/link/tls/listen_certificate": str(cert),
        "transport/link/tls/listen_private_key": str(key),
    }
    with open_session(BusSettings(listen=(f"tls/127.0.0.1:{port}",), overrides=listen)):
        stranger = BusSettings(
            mode="client",
            connect=(f"tls/localhost:{port}",),
            overrides={"transport/auth/usrpwd/user": "u", "transport/auth/usrpwd/password": "p"},
        )  # no root CA: the service's certificate is nobody it trusts
        with pytest.raises(BusError) as refused, open_session(stranger):
            pass
    message = str(refused.value)
    assert "the TLS handshake failed" in message, message
    assert "nothing listens there" in message
    missing = BusSettings(
        mode="client",
        connect=(f"tls/localhost:{port}",),
        overrides={"transport/link/tls/root_ca_certificate": str(tmp_path / "none.pem")},
    )
    with (
        pytest.raises(BusError, match=r"root_ca_certificate names .*none.pem', which does not"),
        open_session(missing),
    ):
        pass
    assert ca.is_file()


@pytest.mark.parametrize(
    "argv", [["serve"], ["sim", "pusher"], ["monitor"], ["tail"], ["router"], ["observe"]]
)
def test_c_is_config_as_in_zenoh_s_tools(argv: list[str]) -> None:
    parser = build_parser(argv[0])
    args = parser.parse_args([*argv, "-c", "z.json5", "-m", "client", "-e", "tcp/1.2.3.4:7447"])
    assert args.zenoh_config == Path("z.json5") and args.mode == "client"
    assert args.connect == ["tcp/1.2.3.4:7447"]


@pytest.mark.parametrize(("command", "mode"), [("monitor", "client"), ("tail", "client"),
                                               ("serve", "peer"), ("sim", "peer")])  # fmt: skip
def test_the_help_says_the_mode_the_command_takes(
    command: str, mode: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        main([command, *(["pusher"] if command == "sim" else []), "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"zenoh mode (default: {mode}, or what the zenoh config file says)" in text


def test_monitor_defaults_to_client_as_its_help_says() -> None:
    from sensorimotor.cli.monitor import monitor_settings

    args = build_parser("monitor").parse_args(["monitor"])
    assert monitor_settings(args).mode == "client"
