"""``python -m sensorimotor``: the ``sct`` command."""

import sys

from sensorimotor.cli.main import main

sys.exit(main())
