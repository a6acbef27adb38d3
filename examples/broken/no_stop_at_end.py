"""Broken on purpose: when the plant ends it exits without its final command (zero
torque, amplifiers disabled); otherwise a correct PD. `msr-hil conform --controller
"python3 examples/broken/no_stop_at_end.py"` fails exactly "stops when the plant ends"."""

import sys

from pd_loop import run

sys.exit(run("broken-no-stop", stop_at_end=False))
