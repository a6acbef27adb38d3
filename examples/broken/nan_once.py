"""Broken on purpose: its 200th torque is NaN (the client library refuses to send it, the
controller sends the one before instead); otherwise a correct PD. `msr-hil conform
--controller "python3 examples/broken/nan_once.py"` fails exactly the rule "at most one
command per fresh read, none NaN or infinite"."""

import sys

from pd_loop import run

sys.exit(run("broken-nan-once", nan_at=200))
