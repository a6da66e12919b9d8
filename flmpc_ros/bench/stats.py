"""Summary statistics the bench modes report alike."""

import numpy as np


def percentiles(values):
    """Return the median, 99th percentile and maximum of an array (None for each if empty)."""
    if values.size == 0:
        return {'p50': None, 'p99': None, 'max': None}
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max())}
