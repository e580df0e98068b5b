"""Reference power-law noise from the `colorednoise` package for tests/learning/rl_noise_conformance.rs.

Prints JSON: `series` (COUNT series of LENGTH samples, exponent 2) and `chunk_variance`, the
sample variance of many chunk-length (25) Brownian series.
"""
import json
import sys

import colorednoise
import numpy as np

COUNT, LENGTH, CHUNK = 200, 256, 25

rng = np.random.default_rng(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
series = colorednoise.powerlaw_psd_gaussian(2, (COUNT, LENGTH), random_state=rng)
chunks = colorednoise.powerlaw_psd_gaussian(2, (8000, CHUNK), random_state=rng)
json.dump({"series": series.tolist(), "chunk_variance": float(np.mean(chunks**2))}, sys.stdout)
