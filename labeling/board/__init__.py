"""The ``board`` labeling method as an ordered list of stages (:mod:`.method`); see its docstring."""

from nerfpose.labeling.board.method import (
    STAGES,
    TRACE_STAGES,
    BoardConfig,
    BoardLabels,
    label_board,
    n_settings,
)
from nerfpose.labeling.board.photometry import board_outline_mm

__all__ = ["STAGES", "TRACE_STAGES", "BoardConfig", "BoardLabels", "board_outline_mm", "label_board", "n_settings"]
