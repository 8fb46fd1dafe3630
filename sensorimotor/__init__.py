"""sensorimotor: the sensorimotor-contingency agents of Maye & Engel (ICRA 2011) as a service.

The distribution ``sensorimotor`` installs one import package of its own, this one, and the
pure model ``sct_model``.  The repository keeps its folders at the top level; installed, they
live here: :mod:`sensorimotor.store` (the event log), :mod:`sensorimotor.services` (the SMC
service and the wire protocol), :mod:`sensorimotor.adapters` (the worlds and the robot),
:mod:`sensorimotor.experiments` (the paper's figures and the studies), :mod:`sensorimotor.cli`
(the ``sct`` command).
"""

from __future__ import annotations

from typing import Any

DISTRIBUTION = "sensorimotor"
"""The name on PyPI (``pip install sensorimotor``); ``sct`` there is another project."""


def __getattr__(name: str) -> Any:
    """``__version__``, read from the installed distribution when first asked for (reading
    package metadata costs a tenth of a second at every start of ``sct``)."""
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version(DISTRIBUTION)
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"


__all__ = ["DISTRIBUTION", "__version__"]
