"""Broken on purpose: in realtime it sleeps two control periods after each command, so
every cycle overruns its deadline; otherwise a correct PD. `msr-hil conform --controller
"python3 examples/broken/slow.py"` fails exactly "keeps its period"."""

import sys

from pd_loop import run

sys.exit(run("broken-slow", dawdle_periods=2))
