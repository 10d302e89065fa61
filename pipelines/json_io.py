"""Plain JSON out of our results: numpy scalars and arrays become numbers and lists, NaN and
infinity (a loss never computed, a rate of nothing) become null, anything else (a path, an enum) its str()."""

from __future__ import annotations

import math
import numpy as np


def to_jsonable(x):
    """`x` with every value JSON can hold strictly (`json.dumps(..., allow_nan=False)` accepts it)."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if x is None or isinstance(x, (bool, int, str)):
        return x
    return str(x)
