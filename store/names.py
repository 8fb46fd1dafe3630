"""Where a log is when none is named: the ``--db`` default and the variable that overrides it.

Standard library only (``sct COMMAND --help`` shows them without importing SQLAlchemy).
"""

from __future__ import annotations

DEFAULT_DB = "sct.db"
"""The log in the working folder when neither ``--db`` nor ``$SCT_DB`` names one."""
ENV_DB = "SCT_DB"
"""The environment variable that names the log when ``--db`` is left out."""
