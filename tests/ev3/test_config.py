"""The robot file: the shipped example is the defaults, and every mistake names its key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from sensorimotor.adapters.ev3.config import (
    RobotConfig,
    RobotConfigError,
    load_robot,
    robot_from_dict,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "adapters" / "ev3" / "robot.example.toml"


def test_the_example_file_is_the_defaults() -> None:
    loaded = load_robot(EXAMPLE)
    assert loaded == RobotConfig(source=EXAMPLE.name)
    assert loaded.ports.motors == ("B", "C", "A", "D")
    assert loaded.drive.degrees(loaded.drive.little_cm) == 41  # 2 cm on a 5.6 cm wheel


def test_ports_are_case_insensitive_and_one_drive_motor_is_enough() -> None:
    config = robot_from_dict(
        {"ports": {"drive": "c", "left_arm": "a", "right_arm": "b", "ultrasonic": 4}}
    )
    assert config.ports.drive == ("C",) and config.ports.ultrasonic == "4"
    assert config.drive.polarity == (1,)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"ports": {"left_arm": "E"}}, "[ports] left_arm port 'E' is not one of A, B, C, D"),
        ({"ports": {"ultrasonic": 5}}, "[ports] ultrasonic port 5 is not one of 1, 2, 3, 4"),
        ({"ports": {"drive": ["B", "C", "D"]}}, "[ports] drive must name one or two"),
        ({"ports": {"right_arm": "B"}}, "[ports] right_arm port B is already used by drive"),
        ({"ports": {"lefft_arm": "A"}}, "[ports] unknown key 'lefft_arm'"),
        ({"arms": {"down_deg": 90.5}}, "[arms] down_deg must be an integer, got 90.5"),
        ({"arms": {"tolerance_deg": 90}}, "[arms] tolerance_deg (90.0) must be smaller"),
        ({"drive": {"polarity": [1]}}, "[drive] polarity must hold one 1 or -1 per drive motor"),
        ({"drive": {"speed": 0}}, "[drive] speed must be in 1..100, got 0"),
        ({"drive": {"little_cm": 6.0}}, "[drive] little_cm (6.0) must not be larger"),
        ({"sensor": {"sample_hz": "fast"}}, "[sensor] sample_hz must be a number, got 'fast'"),
        ({"brick": {"transport": "serial"}}, "[brick] transport 'serial' is not one of usb"),
        ({"brick": {"transport": "bluetooth"}}, "[brick] host is required with transport"),
        ({"brick": {"transport": "tcp", "host": "X"}}, "[brick] address is required"),
        (
            {"brick": {"transport": "tcp", "host": "X", "address": "localhost"}},
            "[brick] address 'localhost' is not HOST:PORT",
        ),
        ({"observer": {"rewards": "nobody"}}, "[observer] rewards 'nobody' is not one of"),
        ({"wheels": {}}, "unknown table [wheels]"),
        ({"arms": 3}, "[arms] must be a table"),
    ],
)
def test_mistakes_name_the_table_key_and_port(data: dict[str, Any], message: str) -> None:
    with pytest.raises(RobotConfigError) as caught:
        robot_from_dict(data, source="robot.toml")
    assert str(caught.value).startswith("robot.toml")
    assert message in str(caught.value)


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(RobotConfigError, match="does not exist"):
        load_robot(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ports\nleft_arm = 'A'\n")
    with pytest.raises(RobotConfigError, match="is not valid TOML"):
        load_robot(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[ports]\nleft_arm = 'Q'\n")
    with pytest.raises(RobotConfigError, match=r"^wrong.toml: \[ports\] left_arm port 'Q'"):
        load_robot(wrong)
