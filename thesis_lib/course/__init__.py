"""Course helpers: exercise checks and a small evolution strategy to compare with the GA."""
