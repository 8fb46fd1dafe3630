"""Filming a world: the GIF it writes, ``sct render`` in process and live on the bus."""

from __future__ import annotations

from pathlib import Path

import pytest
from PIL import Image

from sensorimotor.adapters.sim.draw import Caption, draw_world
from sensorimotor.adapters.sim.film import Film
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.cli.main import main
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ports import free_port
from tests.waiting import CEILING_S


def frames_of(path: Path) -> list[Image.Image]:
    with Image.open(path) as gif:
        out = []
        for i in range(gif.n_frames):
            gif.seek(i)
            out.append(gif.convert("RGB"))
        return out


def test_film_writes_a_looping_gif(tmp_path: Path) -> None:
    world = PusherWorld()
    _, info = world.reset(seed=0)
    film = Film(fps=5)
    for t, action in enumerate((3, 3, 5, 0)):
        film.add(draw_world(world, info, Caption(step=t)))  # (Pillow merges equal frames)
        _, _, info = world.step(action)
    path = film.save(tmp_path / "w.gif")
    frames = frames_of(path)
    assert len(frames) == 4 and frames[0].size == (320, 240)
    with Image.open(path) as gif:
        assert gif.info["loop"] == 0 and gif.info["duration"] == 200
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_empty_film_and_too_many_frames_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no frames to save"):
        Film().save(tmp_path / "x.gif")
    film = Film(max_frames=1)
    film.add(Image.new("RGB", (160, 120)))
    with pytest.raises(ValueError, match="more than 1 frames"):
        film.add(Image.new("RGB", (160, 120)))


def test_render_films_the_windows_of_a_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "pusher.gif"
    argv = ["render", "pusher", "--steps", "60", "--window", "1-10", "--window", "41-60"]
    code = main([*argv, "--every", "2", "--out", str(out)])
    assert code == 0
    assert len(frames_of(out)) == 5 + 10
    assert "60 steps" in capsys.readouterr().err
    again = tmp_path / "again.gif"
    assert main([*argv, "--every", "2", "--out", str(again)]) == 0
    assert again.read_bytes() == out.read_bytes()  # same seed, same film


def test_render_live_follows_a_running_service(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "live.gif"
    with (
        open_session(BusSettings(listen=(endpoint,))) as session,
        SMCService(session, InMemoryRecorder(), service_id="render-test") as service,
    ):
        argv = ["render", "arena", "--live", "--connect", endpoint, "--steps", "30"]
        code = main([*argv, "--window", "1-30", "--out", str(out), "--run", "filmed"])
        assert service.wait_idle(CEILING_S)
        logged = [s.event for s in service.recorder.read()]  # type: ignore[attr-defined]
    assert code == 0
    assert len(frames_of(out)) == 30
    assert sum(e.kind == "action" for e in logged) == 31 and logged[0].run == "filmed"
    assert "30 steps" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--window", "5"], "--window '5'; allowed: FIRST-LAST steps"),
        (["--window", "9-3"], "--window '9-3'; allowed: FIRST-LAST"),
        (["--out", "x.png"], "--out x.png; allowed: a file name ending in .gif"),
        (["--window", "1-100000"], "film 100000 frames; allowed: at most 3000"),
        (["--steps", "10", "--window", "20-30"], "--steps 10 ends before the first --window"),
        (["--connect", "tcp/127.0.0.1:7447"], "--connect: bus flags need --live"),
    ],
)
def test_bad_render_flags_say_what_is_allowed(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = main(["render", "pusher", "--out", str(tmp_path / "w.gif"), *argv])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--every", "0"], "argument --every: 0 is out of range; allowed: an integer >= 1"),
        (["--fps", "0"], "argument --fps: 0 is out of range; allowed: more than 0, up to 50"),
        (["--fps", "nan"], "argument --fps: 'nan'; allowed: a finite number"),
    ],
)
def test_bad_render_numbers_are_refused_as_the_flags_are_parsed(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["render", "pusher", "--out", str(tmp_path / "w.gif"), *argv])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_render_films_the_run_train_pusher_makes(tmp_path: Path) -> None:
    from sensorimotor.cli.render import Filming
    from sensorimotor.cli.render import main as render
    from sensorimotor.experiments.training import train_pusher

    figures = train_pusher(800, 5)
    filmed = render("pusher", tmp_path / "t.gif", steps=800, seed=5, filming=Filming(((791, 800),)))
    assert (filmed["rewards"], filmed["penalties"]) == (figures["rewards"], figures["penalties"])
    assert filmed["frames"] == 10 and filmed["steps"] == 800
