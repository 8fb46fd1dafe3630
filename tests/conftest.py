"""What every test process needs, whoever started it."""

from __future__ import annotations

import signal

# A command started in the background by a shell without job control (`make test &`, a CI
# runner) inherits SIGINT ignored, and every process the tests start would inherit that too, so
# the tests of Ctrl-C would find it unheeded.  A handled signal is reset to its default in a
# child at exec, so handling it here gives each child Python's own KeyboardInterrupt again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
