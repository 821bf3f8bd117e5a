"""The learned suction map's training (train, data, augment) and evaluation (evaluate, topk, and
real for the real scene). The network itself is :mod:`planner.affordance.learned`."""
