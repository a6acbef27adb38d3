"""Broken on purpose: ignores the torque limits it was configured with (the amplifiers
still clip); otherwise a correct PD. `msr-hil conform --controller
"python3 examples/broken/no_limit.py"` fails exactly "respects the torque limits it was
configured with"."""

import sys

from pd_loop import run

sys.exit(run("broken-no-limit", saturate=False))
