"""BOP19 evaluation: the pose errors (metrics), the split's ground truth (split), results files
(results_io) and the average recalls (scoring)."""
