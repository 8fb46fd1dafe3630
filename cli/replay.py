"""``sct replay``: fold a log into a fresh model, with any history lengths and belief."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from sensorimotor.cli.command import add_command
from sensorimotor.cli.dbarg import add_db_argument, db_value
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.numbers import integer_in, number_in
from sensorimotor.cli.runargs import parse_histories

SUMMARY = "fold a log into a fresh model (any history lengths, belief; determinism check)"
DESCRIPTION = (
    "Replay the event log in seq order into a fresh model. Any history lengths and belief "
    "settings may be given; --verify recomputes every recorded decision from the state before "
    "it and reports the share that matches."
)
HISTORY_ALLOWED = (
    "allowed: distinct integers >= 1 separated by commas, e.g. 1,2,3, or run (each run's "
    "own), either followed by ,mix for the belief over them mixed (e.g. 1,2,3,mix or mix)"
)


def replay_histories(text: str | None) -> tuple[int, ...] | None:
    """``"1,2,3"`` -> (1, 2, 3); None or "run" -> None (each run's own history lengths); a
    ``mix`` item is left out (:func:`replay_mixture` reads it)."""
    if text is None:
        return None
    items = [item.strip().lower() for item in text.split(",")]
    if items.count("mix") > 1:
        raise UsageError(f"--history {text!r}: mix given twice; {HISTORY_ALLOWED}")
    rest = [item for item in items if item != "mix"]
    if rest in ([], ["run"]):
        return None
    if "run" in rest:
        raise UsageError(f"--history {text!r}: run with history lengths; {HISTORY_ALLOWED}")
    try:
        return parse_histories(",".join(rest))
    except UsageError:
        raise UsageError(f"--history {text!r}; {HISTORY_ALLOWED}") from None


def replay_mixture(text: str | None) -> bool:
    """Whether ``--history`` asks for the belief over the history lengths mixed (``mix``)."""
    return text is not None and "mix" in (item.strip().lower() for item in text.split(","))


def main(
    db: str,
    *,
    histories: Sequence[int] | None = None,
    belief: str = "window",
    window: int = 10,
    decay: float = 0.8,
    mixture: bool = False,
    hazard: float = 0.1,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    verify: bool = False,
    use_snapshots: bool = True,
    save_snapshot: bool = False,
    progress: bool | None = None,
    timeline_points: int = 40,
    strict: bool = False,
) -> dict[str, Any]:
    """Replay the log at ``db``; the JSON-ready report (see ``ReplayResult.report``).

    ``verify`` recomputes every recorded decision with what decided it: each run's own
    history lengths, strategy and seed, whatever ``histories`` asks for the refold (a second
    fold where ``histories`` is given; the report's ``determinism.histories`` says so).
    ``mixture``: the belief keeps the history lengths mixed too (``belief_mix`` per agent)."""
    from sct_model.belief import BeliefConfig
    from sensorimotor.cli.progress import replay_bar
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.replay import replay

    if mixture and belief == "none":
        raise UsageError("--history ...,mix asks for a belief, --belief none for none; drop one")
    config = (
        None
        if belief == "none"
        else BeliefConfig(belief, window=window, decay=decay, mixture=mixture, hazard=hazard)
    )
    if upto is not None and upto < 0:
        raise UsageError(f"--upto {upto}: give a seq >= 0")
    with SqlLog.open(db, create=False, readonly=not save_snapshot) as log:
        with replay_bar(progress) as bar:
            result = replay(
                log,
                histories=histories,
                belief=config,
                upto=upto,
                run=run,
                agent=agent,
                verify=verify and histories is None,
                use_snapshots=use_snapshots,
                save=save_snapshot,
                progress=bar,
                timeline_points=timeline_points,
                strict=strict,
            )
        if not result.fold.agents and (run is not None or agent is not None):
            raise UsageError(
                f"no events of run {run or '*'!r}, agent {agent or '*'!r} in {log.where}"
            )
        report = result.report()
        report["log"] = log.where
        if verify:
            if histories is not None:  # the decisions were made with the run's own
                checked = replay(
                    log, belief=None, upto=upto, run=run, agent=agent, verify=True, strict=strict
                )
                report["determinism"] = checked.fold.verify_stats()
            report["determinism"]["histories"] = "each run's own"
        return report


def print_report(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    from sensorimotor.cli.monitor.render import NO_EVIDENCE, no_evidence

    console = Console(markup=False)  # run, agent, world and object names are data, not markup
    source = (
        f"from the snapshot at seq {report['snapshot_seq']} + " if report["snapshot_seq"] else ""
    )
    console.print(
        f"{report['log']}: folded {source}{report['folded_events']} events up to seq "
        f"{report['last_seq']} in {report['seconds']:.2f} s ({report['version_tag']})"
    )
    for a in report["agents"]:
        episodes = f"{a['episodes']} episode{'' if a['episodes'] == 1 else 's'}"
        console.print(  # a line of its own: a table's title wraps at the table's width
            f"{a['run']} / {a['agent']} ({a['world']}): {a['steps']} steps, "
            f"{episodes}, {a['rewards']} rewards, {a['penalties']} penalties"
        )
        table = Table("h", "SMCs", "contexts", "possible SMCs")
        for h, row in a["histories"].items():
            table.add_row(h, str(row["smcs"]), str(row["contexts"]), str(row["possible_smcs"]))
        console.print(table)
        beliefs = {h: b for h, b in a["belief"].items() if b}
        for h, b in beliefs.items():
            if no_evidence(b):
                console.print(f"  belief h={h}: {NO_EVIDENCE} (no object predicts these steps)")
                continue
            ranked = ", ".join(
                f"{label} {p:.2f}" for label, p in sorted(b.items(), key=lambda x: -x[1])
            )
            console.print(f"  belief h={h}: {ranked}")
        mixed = a.get("belief_mix")
        if mixed and not no_evidence(mixed):
            ranked = ", ".join(
                f"{label} {p:.2f}" for label, p in sorted(mixed.items(), key=lambda x: -x[1])
            )
            console.print(f"  belief, h mixed: {ranked}")
        elif mixed:
            console.print(f"  belief, h mixed: {NO_EVIDENCE} (no object predicts these steps)")
    if "determinism" in report:
        d = report["determinism"]
        console.print(
            f"determinism: {d['matches']} of {d['decisions']} recorded actions recomputed "
            f"the same ({100 * d['share']:.2f} %), with each run's own history lengths, "
            "strategy and seed"
        )
        if d.get("first_mismatch"):
            console.print(mismatch_text(d["first_mismatch"]), style="red")


def mismatch_text(m: dict[str, Any]) -> str:
    """The first decision that differs, in words."""
    rec, new = m["recorded"], m["recomputed"]
    return (
        f"first difference: run {m['run']!r} agent {m['agent']!r}, episode {m['episode']} "
        f"t={m['t']}: the log has a={rec['a']} ({rec['mode']}), the fold decides "
        f"a={new['a']} ({new['mode']}) from the state before it"
    )


def warn_skipped(report: dict[str, Any]) -> None:
    """A warning on stderr for the events of the log that the fold refused."""
    skipped = report.get("skipped")
    if not skipped:
        return
    first = skipped["first"][0]
    print(
        f"warning: skipped {skipped['count']} event(s) the fold refuses (a log written before "
        f"the write-time rule, or by hand); the first: seq {first['seq']}: {first['reason']}. "
        "`sct log info --check` lists them; --strict refuses such a log",
        file=sys.stderr,
    )


def _run(args: argparse.Namespace) -> int:
    report = main(
        db_value(args),
        histories=replay_histories(args.history),
        belief=args.belief,
        window=args.window,
        decay=args.decay,
        hazard=args.hazard,
        mixture=replay_mixture(args.history),
        upto=args.upto,
        run=args.run,
        agent=args.agent,
        verify=args.verify,
        use_snapshots=not args.no_snapshots,
        save_snapshot=args.snapshot,
        progress=False if args.json else None,
        timeline_points=args.timeline if args.json else 0,
        strict=args.strict,
    )
    warn_skipped(report)
    if args.json:
        print(json.dumps(report))
    else:
        print_report(report)
    determinism = report.get("determinism")
    if determinism is not None and determinism["matches"] < determinism["decisions"]:
        if args.json:
            print(mismatch_text(determinism["first_mismatch"]), file=sys.stderr)
        return 1
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(sub, "replay", summary=SUMMARY, description=DESCRIPTION, run=_run)
    add_db_argument(p)
    p.add_argument(
        "--history",
        metavar="H,H,...[,mix]",
        default=None,
        help=(
            "history lengths to fold, e.g. 1,2,3,4,5 (default: each run's own); an item mix "
            "adds the belief over them mixed (shrinkage over h), e.g. 1,2,3,mix or mix"
        ),
    )
    p.add_argument(
        "--upto",
        type=integer_in("seq", 0),
        metavar="SEQ",
        default=None,
        help="fold only seq <= SEQ",
    )
    p.add_argument("--run", default=None, help="only this run")
    p.add_argument("--agent", default=None, help="only this agent")
    p.add_argument(
        "--verify",
        action="store_true",
        help=(
            "recompute each recorded action with the run's own history lengths, strategy and "
            "seed (whatever --history says) and report the share that matches; below 100 %% "
            "exits 1 naming the first step that differs (slower)"
        ),
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse a log that holds an event the fold does not take (default: skip it, warn)",
    )
    p.add_argument("--json", action="store_true", help="print a machine-readable summary")
    p.add_argument(
        "--belief",
        choices=("window", "leaky", "bayes", "none"),
        default="window",
        help="belief integration (default: window)",
    )
    p.add_argument(
        "--window",
        type=integer_in("steps", 1),
        default=10,
        help="window belief: steps (default 10)",
    )
    p.add_argument(
        "--decay",
        type=number_in("decay", 0.0, 1.0),
        default=0.8,
        help="leaky belief: decay, 0 to 1 (default 0.8)",
    )
    p.add_argument(
        "--hazard",
        type=number_in("hazard", 0.0, 1.0),
        default=0.1,
        help="bayes belief: the chance per step that the object is swapped, 0 to 1 (0.1)",
    )
    p.add_argument(
        "--timeline",
        type=integer_in("samples", 0),
        default=40,
        metavar="N",
        help="with --json: about N belief samples per agent (default 40; 0: none)",
    )
    p.add_argument(
        "--no-snapshots", action="store_true", help="ignore snapshots: fold the whole log"
    )
    p.add_argument(
        "--snapshot", action="store_true", help="store a snapshot of the result in the log"
    )
