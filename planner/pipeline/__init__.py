"""plan(): the stages composed (run), the state of one run (context), the checks of its inputs
(inputs) and why no multiple-cup grasp was found (no_multi_reason)."""

from planner._moved import moved_names

# The names of the module this package replaced, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
