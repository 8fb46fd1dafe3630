"""The README's Python examples and the scripts in examples/ run as a newcomer would run them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def readme_blocks() -> list[str]:
    """The Python blocks of README.md and docs/interop.md."""
    blocks = []
    for doc in ("README.md", "docs/interop.md"):
        text = (ROOT / doc).read_text(encoding="utf-8")
        blocks += re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    return blocks


def run_script(tmp_path: Path, name: str, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=tmp_path,  # from another folder, as a user would
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_readme_has_its_python_examples() -> None:
    blocks = readme_blocks()
    assert len(blocks) >= 3
    assert any("SMCModel" in b for b in blocks) and any("gymnasium" in b for b in blocks)


@pytest.mark.parametrize("index", range(len(readme_blocks())))
def test_readme_python_block_runs(index: int, capsys: pytest.CaptureFixture[str]) -> None:
    code = readme_blocks()[index]
    exec(compile(code, f"python block {index + 1}", "exec"), {"__name__": "readme"})
    if "SMCModel" in code:
        out = capsys.readouterr().out.splitlines()
        assert 0.0 <= float(out[0]) <= 1.0  # a probability
        assert set(eval(out[1])) == {"can", "box"}  # belief in the two objects met


def test_every_example_is_tested() -> None:
    tested = {"model_in_a_world.py", "refold_and_plot.py", "custom_adapter.py", "gym_and_smc.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_model_in_a_world(tmp_path: Path) -> None:
    out = run_script(tmp_path, "model_in_a_world.py", "--steps", "1500")
    assert "steps: 1500" in out and "smcs: {1: " in out and "pushed: {'can'" in out


def test_refold_and_plot(tmp_path: Path) -> None:
    out = run_script(tmp_path, "refold_and_plot.py", "--steps", "1200", "--out", "b.png")
    assert "SMCs per history length {1: " in out and "5: " in out
    png = tmp_path / "b.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_refold_an_existing_log(tmp_path: Path) -> None:
    db = tmp_path / "given.db"
    run_script(tmp_path, "custom_adapter.py", "--steps", "50", "--db", str(db))
    out = run_script(tmp_path, "refold_and_plot.py", "--db", str(db), "--out", "c.png")
    assert "lamp-1/lamp-robot: SMCs per history length" in out


def test_custom_adapter_drives_the_service_over_zenoh(tmp_path: Path) -> None:
    out = run_script(tmp_path, "custom_adapter.py", "--steps", "300")
    assert "steps: 300" in out
    assert (
        "determinism: {'decisions': 301, 'matches': 301, 'share': 1.0, 'first_mismatch': None}"
        in out
    )
    share = float(re.search(r"rewarded share: ([0-9.]+)", out).group(1))  # type: ignore[union-attr]
    assert share > 0.2  # it learns to stay under the lamp (a random walk: about 0.1)


def test_gym_and_smc(tmp_path: Path) -> None:
    out = run_script(tmp_path, "gym_and_smc.py", "--steps", "1500")
    assert out.startswith("q-learning: {'reward per step': ") and "\nsmc: {" in out
