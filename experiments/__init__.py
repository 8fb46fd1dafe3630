"""The paper's experiments and the studies beyond it, in process, each writing its event log.

``sct experiment NAME --out DIR`` (:mod:`sensorimotor.cli.experiment`) runs one. Each module holds
one experiment (``EXPERIMENT``: settings, run, headline): :mod:`.fig3` (the arena, section III-A),
:mod:`.fig4`, :mod:`.fig5`, :mod:`.fig6` (the pusher, III-B), :mod:`.beyond` (IV-B); and issue 16's
studies: :mod:`.baselines` (plain learners on the same task), :mod:`.recognition` (recognition
without contingencies), :mod:`.twins` (look-alike objects, and a variant where only the
contingencies work), :mod:`.nullmodel` (a null model for Fig. 3c) and :mod:`.prediction` (log-loss
per h and a mixture over h), :mod:`.sensitivity` (what moves Fig. 6's can/box ratio: the
exploitation criterion and the world's parameters); and issue 25's :mod:`.active` (active
perception and the swap filter). :mod:`.common` has the event log, the agent, seeds and
statistics, :mod:`.parallel` the runner of an experiment's runs (serially, in worker processes
or on a Ray cluster, with the same log and results), :mod:`.pusher` the pusher's worlds and
tallies, :mod:`.plots` the figures (the only matplotlib importer). These are experiment
harnesses: they run a world and the model in one loop (:func:`sensorimotor.services.driver.drive`,
the agent in this process) and never touch the bus or the store (the caller passes a sink for
the events).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["NAMES", "experiment"]

NAMES: tuple[str, ...] = (
    "fig3",
    "fig4",
    "fig5",
    "fig6",
    "beyond",
    "baselines",
    "recognition",
    "twins",
    "nullmodel",
    "prediction",
    "sensitivity",
    "active",
    "planning",
    "history",
)
"""The experiments, in the paper's order."""


def experiment(name: str) -> Any:
    """The :class:`~sensorimotor.experiments.common.Experiment` called ``name``."""
    if name not in NAMES:
        raise ValueError(f"unknown experiment {name!r}; allowed: {', '.join(NAMES)}")
    return importlib.import_module(f"{__name__}.{name}").EXPERIMENT
