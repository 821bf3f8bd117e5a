"""What the stages compute with: the work split over the cores (threads), column reductions and row
takes of tall arrays (short_axes), counting sorts (bucket_order) and the cubes of the compiled
searches (cube_grid)."""
