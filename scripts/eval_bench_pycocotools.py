#!/usr/bin/env python3
"""Peer timing for benches/eval.rs: pycocotools COCOeval (bbox) on given files.

Usage: eval_bench_pycocotools.py GT.json DT.json RUNS
Prints one JSON object: medians in seconds of (a) load GT + loadRes + evaluate + accumulate +
summarize and (b) evaluate + accumulate + summarize on loaded objects, and the 12 stats.
"""

import contextlib
import io
import json
import statistics
import sys
import time

from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval


def run(gt_path, dt_path, coco_gt=None, coco_dt=None):
    with contextlib.redirect_stdout(io.StringIO()):
        if coco_gt is None:
            coco_gt = COCO(gt_path)
            coco_dt = coco_gt.loadRes(dt_path)
        ev = COCOeval(coco_gt, coco_dt, iouType="bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev.stats


def main():
    gt_path, dt_path, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
    full, evals = [], []
    stats = None
    for _ in range(runs):
        t0 = time.perf_counter()
        stats = run(gt_path, dt_path)
        full.append(time.perf_counter() - t0)
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO(gt_path)
        coco_dt = coco_gt.loadRes(dt_path)
    for _ in range(runs):
        t0 = time.perf_counter()
        run(gt_path, dt_path, coco_gt, coco_dt)
        evals.append(time.perf_counter() - t0)
    print(json.dumps({
        "load_eval_median_s": statistics.median(full),
        "eval_median_s": statistics.median(evals),
        "stats": [float(s) for s in stats],
    }))


if __name__ == "__main__":
    main()
