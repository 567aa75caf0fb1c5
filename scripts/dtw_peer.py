#!/usr/bin/env python3
"""Times the DTW peer (dtaidistance, C) on the anchors' size, 5000 x 5000 x 8 random walks,
with and without the warping path, median of 5 runs (single thread). Run it right before or
after `cargo bench -p tactus-learners --bench building_blocks -- dtw` to compare side by side.
Needs `pip install dtaidistance numpy`."""
import statistics
import time

import numpy as np
from dtaidistance import dtw, dtw_ndim

rng = np.random.default_rng(1)
a = np.cumsum(rng.uniform(-1, 1, (5000, 8)), axis=0)
b = np.cumsum(rng.uniform(-1, 1, (5000, 8)), axis=0)


def median_ms(f, runs=5):
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def with_path():
    _, paths = dtw_ndim.warping_paths(a, b, use_c=True)
    return dtw.best_path(paths)


print(f"dtaidistance distance only: {median_ms(lambda: dtw_ndim.distance(a, b, use_c=True)):.1f} ms")
print(f"dtaidistance with path:     {median_ms(with_path):.1f} ms")
