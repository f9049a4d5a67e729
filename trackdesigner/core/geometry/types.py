"""Array types shared by every module: ``FloatArray``, a float64 numpy array of any shape."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
