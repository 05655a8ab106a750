"""Anchor generation and per-anchor target assignment (NumPy, vectorised).

The column layout of the ``transformation`` target is shared with ``losses.py``; see
docs/CONVENTIONS.md.
"""

# Columns of the per-anchor ``transformation`` target (docs/CONVENTIONS.md).
ROTATION_COLUMNS = slice(0, 3)
TRANSLATION_COLUMNS = slice(3, 6)
CENTER_OFFSET_COLUMNS = slice(6, 8)
SYMMETRIC_COLUMN = 8
CLASS_COLUMN = 9
STATE_COLUMN = 10
NUM_TRANSFORMATION_TARGET_COLUMNS = 11
