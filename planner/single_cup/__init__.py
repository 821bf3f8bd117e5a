"""Stage 9, the single-cup fallback when no multiple-cup grasp survives (or in single mode): its
poses and trajectory cost (poses), its goal checked by the contact model (goals) and the stage
that ranks them (stage)."""
