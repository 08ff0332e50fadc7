"""Reading and writing the file formats of the stereo benchmarks.

Every reader raises :class:`~stereo_lightning.errors.MissingFileError` (a :class:`FileNotFoundError`) for a
missing file and :class:`~stereo_lightning.errors.InputError` (a :class:`ValueError`) for a malformed one, and both
messages contain the path; :func:`image_size` reads the size of a file from its header. Every writer is atomic:
the bytes go to a temporary file in the destination folder that is then renamed over the target with
:func:`os.replace`, so an interrupted write never leaves a partial file over a good one.

Formats:

* **PFM** (Portable Float Map, used by Middlebury, ETH3D and SceneFlow): a text header
  ``Pf`` (1 channel) or ``PF`` (3 channels), ``width height``, then a scale whose sign gives the
  byte order (negative = little-endian), then float32 rows stored **bottom-up**. The magnitude
  of the scale is not applied to the values (no benchmark uses it that way).
* **KITTI disparity PNG**: uint16 single channel, ``disparity = value / 256``, 0 = no ground truth.
* **Legacy Middlebury 8-bit disparity** (2001-2006, PNG or PGM): ``disparity = value / scale``,
  0 = no ground truth. Palette PNGs and 3-channel files that repeat one value are reduced to one
  gray channel.
* **NPZ**: a NumPy archive holding one 2-D float array (``arr_0`` by default).
* **calib.txt** (Middlebury 2014 / MiddEval3 / ETH3D): ``key=value`` lines, matrices written
  ``[a b c; d e f; g h i]``.
"""

from __future__ import annotations

from stereo_lightning.io.calib import read_middlebury_calib
from stereo_lightning.io.disparity import (
    DisparityEncoding,
    InvalidRule,
    read_disparity,
    read_gray8,
    read_kitti_disparity,
    read_npz_disparity,
    read_png8_disparity,
    write_kitti_disparity,
)
from stereo_lightning.io.images import image_size, read_image, write_image
from stereo_lightning.io.pfm import read_pfm, write_pfm

__all__ = [
    "DisparityEncoding",
    "InvalidRule",
    "image_size",
    "read_disparity",
    "read_gray8",
    "read_image",
    "read_kitti_disparity",
    "read_middlebury_calib",
    "read_npz_disparity",
    "read_pfm",
    "read_png8_disparity",
    "write_image",
    "write_kitti_disparity",
    "write_pfm",
]

