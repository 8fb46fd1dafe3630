"""``sct experiment NAME --out DIR``: reproduce a figure of the paper, or go past it.

Each experiment (:mod:`experiments`) runs its worlds and models in process and
writes, into ``DIR``:

* ``NAME.db``: its event log (an earlier run's is kept: the command refuses to run over it
  unless given ``--overwrite``), which ``sct replay --db DIR/NAME.db``
  folds into the very models it measured;
* ``NAME.json``: its settings, numbers (mean, sd, 95 % interval over seeds) and figure data;
* ``NAME*.png``: its figures (with matplotlib, the optional extra ``figures``).

Every field of the experiment's settings is an option (``--seeds 0-9``, ``--steps 60000``,
``--pole-speed-deg 2`` ...); ``--quick`` starts from a small preset (what the tests run),
options given override it. ``--replot`` redraws the figures from ``NAME.json`` alone.

``--workers N`` runs the experiment's runs (its seeds, of every condition) in N processes on
this machine, ``--ray ADDRESS`` as tasks on a Ray cluster
(:mod:`sensorimotor.experiments.parallel`); the log, the JSON and the figures are those of a
serial run (neither option is in the JSON's ``command``: they change nothing in the results).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shlex
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.numbers import finite, integer_in
from sensorimotor.cli.paths import output_folder

if TYPE_CHECKING:
    from sensorimotor.experiments.parallel import Runner

__all__ = ["main", "parse_values", "register"]


def parse_values(text: str, kind: type) -> tuple[Any, ...]:
    """``"0-4"``, ``"1,2,3"`` or ``"0,1.5,3"`` as a tuple of ``kind`` (ranges for ints)."""
    out: list[Any] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise ValueError(f"{text!r} has an empty item; give values separated by commas")
        span = re.fullmatch(r"(\d+)-(\d+)", part) if kind is int else None
        if span:
            out.extend(range(int(span[1]), int(span[2]) + 1))
        else:
            try:
                value = kind(part)
            except ValueError:
                allowed = "integers or ranges (0,2,5-9)" if kind is int else f"{kind.__name__}s"
                where = repr(part) if part == text.strip() else f"{text!r} holds {part!r}"
                raise ValueError(f"{where}; allowed: {allowed}") from None
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{text!r} holds {part!r}; allowed: finite numbers")
            out.append(value)
    if not out:
        raise ValueError(f"{text!r} holds no value")
    return tuple(out)


def _converter(default: Any, name: str) -> tuple[Callable[[str], Any], str]:
    """The argparse type of a settings field, from its default value; and a metavar."""
    if isinstance(default, bool):
        raise TypeError("booleans are flags")
    if isinstance(default, tuple):
        kind = type(default[0]) if default else int

        def convert(text: str) -> tuple[Any, ...]:
            try:
                return parse_values(text, kind)
            except ValueError as exc:
                raise argparse.ArgumentTypeError(str(exc)) from None

        return convert, "A,B,..." if kind is not int else "N,M-K,..."
    if isinstance(default, float):
        return finite(name.replace("_", " ")), "X"
    if isinstance(default, int) or default is None:
        return int, "N"
    return str, "TEXT"


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_settings(parser: argparse.ArgumentParser, settings: Any) -> None:
    base = settings()
    quick = settings.quick()
    group = parser.add_argument_group("settings (defaults: the full size; --quick: the preset)")
    for field in dataclasses.fields(base):
        default = getattr(base, field.name)
        shown = default if not isinstance(default, tuple) else ",".join(map(str, default))
        small = getattr(quick, field.name)
        hint = f"default {shown}"
        if small != default:
            hint += (
                f"; quick {small if not isinstance(small, tuple) else ','.join(map(str, small))}"
            )
        if isinstance(default, bool):
            group.add_argument(
                _option(field.name),
                dest=field.name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=hint,
            )
            continue
        convert, metavar = _converter(default, field.name)
        group.add_argument(
            _option(field.name),
            dest=field.name,
            type=convert,
            default=None,
            metavar=metavar,
            help=hint,
        )


def _settings(exp: Any, args: argparse.Namespace) -> Any:
    base = exp.settings.quick() if args.quick else exp.settings()
    overrides = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(base)
        if getattr(args, f.name, None) is not None
    }
    try:
        settings = dataclasses.replace(base, **overrides)
        settings.total_steps()
    except (TypeError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    return settings


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def _clean(value: Any) -> Any:
    """NaN and infinities as null (the JSON stays standard)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _remove_log(db: Path) -> None:
    for path in (db, db.with_name(db.name + "-wal"), db.with_name(db.name + "-shm")):
        if path.exists():
            path.unlink()


def main(
    name: str,
    out: Path,
    settings: Any,
    *,
    figures: bool = True,
    progress: bool | None = None,
    command: str | None = None,
    overwrite: bool = False,
    runner: Runner | None = None,
) -> dict[str, Any]:
    """Run experiment ``name`` with ``settings``; write DIR/NAME.db, .json and PNGs there.

    Returns the results (the JSON written) with ``log``, ``json``, ``figures``, ``seconds``.
    ``progress``: a rich progress bar (None: when stderr is a terminal, else a line per run
    done).  An earlier run's log in ``out`` is refused (:class:`UsageError`) unless
    ``overwrite``.  ``runner`` (entered) runs the experiment's runs (default: one after
    another in this process).
    """
    from sensorimotor.experiments import experiment
    from sensorimotor.experiments.common import EventLog
    from sensorimotor.experiments.parallel import Serial
    from sensorimotor.store.discipline import FoldWriter
    from sensorimotor.store.log import SqlLog

    exp = experiment(name)
    runner = runner if runner is not None else Serial()
    out.mkdir(parents=True, exist_ok=True)
    db = _log_path(out, name, overwrite)
    _remove_log(db)
    started = time.perf_counter()
    with SqlLog.open(str(db)) as log:
        events = EventLog(FoldWriter(log).append)  # the write discipline (docs/store.md)
        try:
            with _ProgressBar(progress, settings.total_steps(), name) as bar:
                runner.begin(bar.runs)
                results = exp.run(settings, events, bar.advance, runner)
        except KeyboardInterrupt:
            print(
                f"sct experiment {name}: stopped by Ctrl-C; no results written; the log so far "
                f"is {db}{_kept(runner, db)} (give --overwrite to run again there)",
                file=sys.stderr,
                flush=True,
            )
            raise
        events.flush()
    results["seconds"] = round(time.perf_counter() - started, 1)
    results["log"] = str(db)
    results["events"] = events.count
    results["replay"] = f"sct replay --db {shlex.quote(str(db))}"
    if command:
        results["command"] = command
    results = dict(_clean(json.loads(json.dumps(results, default=_json_default))))
    path = out / f"{name}.json"
    results["json"] = str(path)
    results["figures"] = _draw(results, out) if figures else []
    path.write_text(json.dumps(results, indent=1) + "\n")
    return results


def _log_path(out: Path, name: str, overwrite: bool) -> Path:
    """DIR/NAME.db, refused where an earlier run's log is there (unless ``overwrite``)."""
    db = out / f"{name}.db"
    if db.exists() and not overwrite:
        raise UsageError(
            f"{db} exists (the log of an earlier run); give --overwrite to replace it, "
            "or another --out"
        )
    return db


def _kept(runner: Runner, db: Path) -> str:
    """What the log holds after Ctrl-C: the runs kept whole, the one cut short, the rest."""
    parts = []
    if runner.kept:
        parts.append(
            f"{len(runner.kept)} run(s) whole ({', '.join(runner.kept)}; `sct replay --db "
            f"{shlex.quote(str(db))} --verify` checks them)"
        )
    if runner.cut:
        parts.append(f"cut short, its steps so far: {', '.join(runner.cut)}")
    if runner.lost:
        parts.append(f"not in it: {', '.join(runner.lost)}")
    return f": {'; '.join(parts)}" if parts else ""


def _draw(results: dict[str, Any], out: Path) -> list[str]:
    from sensorimotor.experiments.plots import FiguresUnavailable, draw

    try:
        return [str(p) for p in draw(results, out)]
    except FiguresUnavailable as exc:
        print(f"sct experiment: {exc}", file=sys.stderr)
        return []


class _ProgressBar:
    """A rich progress bar over world steps with the runs done beside it; or, where none is
    shown off a terminal (``show`` None), a line on stderr per run done; or nothing."""

    def __init__(self, show: bool | None, total: int, name: str) -> None:
        self.lines = show is None and not sys.stderr.isatty()
        self.show = sys.stderr.isatty() if show is None else show
        self.total, self.name = total, name
        self._progress: Any = None
        self._task: Any = None

    def __enter__(self) -> _ProgressBar:
        if not self.show:
            return self
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn(f"[bold]{self.name}[/]"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("steps, {task.fields[runs]} runs done"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
        )
        self._progress.start()
        self._task = self._progress.add_task(self.name, total=self.total, runs="0/?")
        return self

    def advance(self, n: int) -> None:
        if self._progress is not None:
            self._progress.advance(self._task, n)

    def runs(self, done: int, started: int) -> None:
        """``done`` of the ``started`` runs are done."""
        if self._progress is not None:
            self._progress.update(self._task, runs=f"{done}/{started}")
        elif self.lines:
            print(f"sct experiment {self.name}: {done} of {started} runs done", file=sys.stderr)
            sys.stderr.flush()

    def __exit__(self, *_exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()


def print_headline(name: str, results: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    from sensorimotor.experiments import experiment

    exp = experiment(name)
    table = Table(
        "figure", "value (mean ± sd [95 % interval] (seeds))", title=f"{name}: {exp.summary}"
    )
    for key, value in exp.headline(results):
        table.add_row(key, value)
    console = Console()
    console.print(table)
    console.print(
        f"{results['events']} events in {results['log']} ({results['seconds']} s); numbers in "
        f"{results['json']}; recompute with: {results['replay']}"
    )
    for fig in results["figures"]:
        console.print(f"figure: {fig}")


def _run(args: argparse.Namespace) -> int:
    from sensorimotor.experiments import experiment

    name = args.experiment_name
    out = Path(args.out)
    if args.replot:
        path = out / f"{name}.json"
        if not path.exists():
            raise UsageError(f"--replot: no {path}; run the experiment first")
        results = json.loads(path.read_text())
        for fig in _draw(results, out):
            print(f"figure: {fig}")
        return 0
    settings = _settings(experiment(name), args)
    output_folder("--out", out)
    command = shlex.join(["sct", "experiment", name, *args.argv])
    _log_path(out, name, args.overwrite)  # before a cluster is joined
    with _runner(args) as runner:
        results = main(
            name,
            out,
            settings,
            figures=not args.no_figures,
            command=command,
            overwrite=args.overwrite,
            runner=runner,
        )
    print_headline(name, results)
    return 0


@contextmanager
def _runner(args: argparse.Namespace) -> Iterator[Runner]:
    """The runner that ``--workers`` or ``--ray`` name, entered (a usage error where it cannot
    run: no Ray, a cluster out of reach)."""
    from sensorimotor.experiments.parallel import RayCluster, RunnerError, Serial, Workers

    runner: Runner
    if args.ray is not None:
        runner = RayCluster(address=args.ray)
    elif args.workers is not None and args.workers > 1:
        runner = Workers(workers=args.workers)
    else:
        runner = Serial()
    stack = ExitStack()
    try:
        entered = stack.enter_context(runner)
    except RunnerError as exc:
        raise UsageError(str(exc)) from None
    with stack:
        yield entered


def register_top(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """The ``experiment`` command alone, without the experiments below it (``sct --help``
    lists it without importing the experiments' settings, the model's)."""
    return sub.add_parser(
        "experiment",
        help="reproduce the paper's figures (fig3-fig6), go past it (beyond), or test it "
        "against baselines (baselines, recognition, twins, prediction, nullmodel); what moves "
        "Fig. 6's can/box ratio (sensitivity)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from sensorimotor.cli.names import EXPERIMENTS

    p = register_top(sub)
    names = p.add_subparsers(dest="experiment_name", metavar="NAME", required=True)
    chosen = _chosen(sys.argv[1:])
    for name, summary in EXPERIMENTS.items():
        q = names.add_parser(name, help=summary)
        q.add_argument("--out", required=True, metavar="DIR", help="folder for the log, JSON, PNGs")
        q.add_argument("--quick", action="store_true", help="start from the small preset")
        q.add_argument("--replot", action="store_true", help="only redraw the figures of DIR")
        q.add_argument("--no-figures", action="store_true", help="write no PNG files")
        q.add_argument(
            "--overwrite",
            action="store_true",
            help="replace the log, JSON and figures of an earlier run in DIR",
        )
        where = q.add_mutually_exclusive_group()
        where.add_argument(
            "--workers",
            type=integer_in("worker processes", 1),
            metavar="N",
            help="run the runs (seeds) in N processes on this machine (default 1: serially); "
            "the same results",
        )
        where.add_argument(
            "--ray",
            metavar="ADDRESS",
            help="run the runs as tasks on the Ray cluster at ADDRESS (auto, HOST:PORT, "
            "ray://HOST:PORT; local: one started here); the same results "
            "(pip install 'sensorimotor[ray]')",
        )
        if chosen in (name, None):
            # the settings flags (they import the experiment, the model): only for the one
            # the command line names, or all where it names none that parsing can see
            from sensorimotor.experiments import experiment

            exp = experiment(name)
            q.description = _doc(exp)
            _add_settings(q, exp.settings)
        q.set_defaults(func=_run_with_argv(q))


def _chosen(argv: list[str]) -> str | None:
    """The experiment a command line names (``sct experiment NAME ...``, or a completion's
    line), "" where it names none (``sct experiment --help``: no settings needed), None where
    it is not ``sct experiment`` at all (a caller building the whole parser)."""
    import os

    line = os.environ.get("COMP_LINE")
    words = line.split()[1:] if line is not None and "_ARGCOMPLETE" in os.environ else argv
    if "experiment" not in words:
        return None
    after = words[words.index("experiment") + 1 :]
    from sensorimotor.cli.names import EXPERIMENTS

    return next((w for w in after if w in EXPERIMENTS), "")


def _doc(exp: Any) -> str | None:
    module = sys.modules.get(exp.run.__module__)
    doc = module.__doc__ if module is not None else None
    return doc.split("\n\n")[0] if doc else None


def _run_with_argv(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    """``_run`` with the options as given (for the command line recorded in the JSON)."""

    def run(args: argparse.Namespace) -> int:
        args.argv = _options_given(args, parser)
        return _run(args)

    return run


def _options_given(args: argparse.Namespace, parser: argparse.ArgumentParser) -> list[str]:
    out: list[str] = []
    for action in parser._actions:
        if not action.option_strings or action.dest in ("help", "overwrite", "workers", "ray"):
            continue
        value = getattr(args, action.dest, None)
        if isinstance(action, argparse.BooleanOptionalAction) and value is not None:
            out.append(action.option_strings[0 if value else 1])
            continue
        if value is None or value is False:
            continue
        flag = action.option_strings[0]
        if value is True:
            out.append(flag)
        elif isinstance(value, tuple):
            out += [flag, ",".join(map(str, value))]
        else:
            out += [flag, str(value)]
    return out
