#!/usr/bin/env python3
"""Developer script: reference DBSCAN labels from scikit-learn for tests/fixtures/dbscan/.

Run once with a Python that has numpy + scikit-learn; the Rust tests read the committed JSON and
need no Python. Distances are written as float64 so both sides see the same matrix.
"""
import json
import pathlib

import numpy as np
import sklearn
from sklearn.cluster import DBSCAN

out = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "dbscan" / "cases.json"
rng = np.random.default_rng(20261212)
cases = []
for k in range(24):
    n = int(rng.integers(5, 45))
    centers = rng.uniform(0, 10, size=(int(rng.integers(1, 5)), 2))
    pts = centers[rng.integers(0, len(centers), size=n)] + rng.normal(0, rng.uniform(0.2, 1.5), size=(n, 2))
    if k % 3 == 0:  # uniform clutter so noise and border points appear
        pts = np.vstack([pts, rng.uniform(0, 10, size=(n // 3, 2))])
    n = len(pts)
    d = np.sqrt(((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1))
    # Quantise so that no distance sits within float noise of eps.
    d = np.round(d, 3)
    eps = float(rng.choice([0.3, 0.5, 0.8, 1.2]))
    min_samples = int(rng.integers(1, 7))
    labels = DBSCAN(eps=eps, min_samples=min_samples, metric="precomputed").fit(d).labels_
    cases.append({"eps": eps, "min_samples": min_samples, "dist": d.flatten().tolist(), "n": n, "labels": labels.tolist()})
out.write_text(json.dumps({"sklearn": sklearn.__version__, "cases": cases}))
print(f"wrote {len(cases)} cases to {out}")
