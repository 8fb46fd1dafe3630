"""sensorimotor: the sensorimotor-contingency agents of Maye & Engel (ICRA 2011) as a service.

The distribution ``sensorimotor`` installs one import package of its own, this one, and the
pure model ``sct_model``.  The repository keeps its folders at the top level; installed, they
live here: :mod:`sensorimotor.store` (the event log), :mod:`sensorimotor.services` (the SMC
service and the wire protocol), :mod:`sensorimotor.adapters` (the worlds and the robot),
:mod:`sensorimotor.experiments` (the paper's figures and the studies), :mod:`sensorimotor.cli`
(the ``sct`` command).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _dist_version

DISTRIBUTION = "sensorimotor"
"""The name on PyPI (``pip install sensorimotor``); ``sct`` there is another project."""

try:
    __version__ = _dist_version(DISTRIBUTION)
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

__all__ = ["DISTRIBUTION", "__version__"]
