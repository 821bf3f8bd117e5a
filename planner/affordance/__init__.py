"""The maps a Scene may carry, each from the depth image and the intrinsics: the analytic seal
estimate (analytic), the learned map (learned, the network) and the support plane that both
estimates leave out (background). :func:`planner.scene.apply_affordance` picks one by name."""

from planner._moved import moved_names

# The names of the module this package replaced, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
