"""Stage 8c, the contact stage: the lip and clearance model of every candidate (stage), disc
samples and plane fits (surface), the clearance cylinder (cylinder), refining and checking
candidates (check), which candidates in which order (order), one surface cut in two (seams), and
their compiled loops (loops, observe_loops)."""

from planner._moved import moved_names

# The names of the module this package replaced, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
