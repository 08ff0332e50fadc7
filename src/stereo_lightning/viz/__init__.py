"""Pictures of disparities, errors and curves: pure functions returning ``(H, W, 3)`` uint8 RGB arrays.

Inputs are NumPy arrays or torch tensors (any device; they are copied to the host). A disparity map may be ``(H, W)``,
``(1, H, W)`` or ``(H, W, 1)``. Everything is drawn with OpenCV, so there is no plotting dependency;
:func:`to_chw_float` converts a picture for ``SummaryWriter.add_image``.

The pictures are split by kind: :mod:`~stereo_lightning.viz.maps` (colour maps of disparities and errors, the
conversions), :mod:`~stereo_lightning.viz.annotate` (grids with titles, colour bars, legends and the composites) and
:mod:`~stereo_lightning.viz.curves` (line plots); every name is importable from here.
"""

from stereo_lightning.viz.annotate import (
    annotated_disparity,
    colorbar,
    disparity_comparison,
    error_legend,
    font_scale,
    make_stereo_grid,
    stack_pictures,
    text_band,
)
from stereo_lightning.viz.curves import plot_curve
from stereo_lightning.viz.maps import KITTI_ERROR_COLORS, colorize_disparity, error_map, error_rate, to_chw_float

__all__ = [
    "KITTI_ERROR_COLORS",
    "annotated_disparity",
    "colorbar",
    "colorize_disparity",
    "disparity_comparison",
    "error_legend",
    "error_map",
    "error_rate",
    "font_scale",
    "make_stereo_grid",
    "plot_curve",
    "stack_pictures",
    "text_band",
    "to_chw_float",
]
