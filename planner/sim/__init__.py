"""The simulation side ([sim] extra): synthetic bins settled in MuJoCo (bins, bin_items, bin_sim),
constructed scenes (builtin, primitives), ray casting (raycast), ground truth (truth_meshes, the
seal map in lip_seal, wrench), the seal judge (seal_judge), the evaluation and the picking
experiment. The planner core never imports it: a scene source that names it does (builtin:,
generated:, :mod:`planner.sources.resolve`)."""

from planner._moved import moved_names

# The names planner.scenes exported, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
