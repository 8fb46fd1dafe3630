"""Entry points for spawned processes (importable, so multiprocessing's spawn finds them)."""

from __future__ import annotations

from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.daemon import ServeSettings, main
from sensorimotor.services.link import AgentLink
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S


def serve(db: str, listen: str, snapshot_every: int = 0) -> None:
    code = main(
        ServeSettings(db=db, bus=BusSettings(listen=(listen,)), snapshot_every=snapshot_every)
    )
    raise SystemExit(code)


def adapt(connect: str, steps: int, seed: int, out: str) -> None:
    with (
        open_session(BusSettings(connect=(connect,))) as session,
        AgentLink(session, "spawned", timeout=1.0, retries=int(CEILING_S)) as link,
    ):
        link.wait_for_service(CEILING_S)  # the service process starts beside this one
        report = run_world(ToyWorld(), link, steps=steps, seed=seed, run="two-procs")
    with open(out, "w") as f:
        f.write(f"{report.steps} {report.rewards}\n")


def adapt_run(connect: str, steps: int, run: str, out: str) -> None:
    """An adapter for ``run`` of agent "again" that writes what its bridge reported."""
    with (
        open_session(BusSettings(connect=(connect,))) as session,
        AgentLink(session, "again", timeout=1.0, give_up_after=CEILING_S) as link,
    ):
        link.wait_for_service(CEILING_S)
        report = run_world(ToyWorld(), link, steps=steps, seed=7, run=run)
    with open(out, "w") as f:
        f.write(f"{report.steps} {report.continued_from or 0} {int(report.ended)}\n")
