#!/usr/bin/env python3
"""Generate COCO bbox-evaluation parity fixtures with pycocotools' own numbers.

Developer-only: run as `/work/.devpy/bin/python scripts/coco_parity.py` from the repo root.
Writes tests/fixtures/coco/<case>/{gt.json,dt.json,expected.json}; the Rust test
tests/coco_parity.rs compares showtell's evaluator against expected.json without Python.

expected.json holds the 12 COCOeval summary stats, per-class AP / AP50 / AR100 sliced from
COCOeval.eval the way summarize() does, and precision/recall/F1 at score thresholds from an
independent Python implementation of the definition in docs/eval.md.

Every case is deterministic (numpy RandomState with a fixed seed per case).
"""

import contextlib
import hashlib
import io
import json
import os
import sys

import numpy as np
import pycocotools
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

OUT = os.path.join("tests", "fixtures", "coco")
PRF_THRESHOLDS = [0.5, 0.25]


def r2(x):
    return float(round(float(x), 2))


def xywh(x0, y0, x1, y1):
    return [r2(x0), r2(y0), r2(x1 - x0), r2(y1 - y0)]


class Case:
    def __init__(self, name, categories):
        self.name = name
        self.images = []
        self.anns = []
        self.dets = []
        self.categories = [{"id": c, "name": f"class_{c}"} for c in categories]

    def image(self, image_id, w=640, h=480):
        self.images.append({"id": image_id, "width": w, "height": h,
                            "file_name": f"{image_id:05d}.png"})

    def gt(self, image_id, cat, box, iscrowd=0, area=None, ann_id=None):
        b = [r2(v) for v in box]
        self.anns.append({
            "id": ann_id if ann_id is not None else len(self.anns) + 1,
            "image_id": image_id, "category_id": cat, "bbox": b,
            "area": r2(area) if area is not None else r2(b[2] * b[3]),
            "iscrowd": iscrowd,
        })

    def det(self, image_id, cat, box, score):
        self.dets.append({"image_id": image_id, "category_id": cat,
                          "bbox": [r2(v) for v in box], "score": float(round(score, 4))})


def jitter_box(rng, box, amount):
    x, y, w, h = box
    dx, dy = rng.normal(0, amount * w), rng.normal(0, amount * h)
    sw, sh = np.exp(rng.normal(0, amount)), np.exp(rng.normal(0, amount))
    return [x + dx, y + dy, max(w * sw, 0.5), max(h * sh, 0.5)]


def random_box(rng, W, H, smin, smax):
    w = rng.uniform(smin, smax)
    h = w * np.exp(rng.normal(0, 0.3))
    x = rng.uniform(0, max(W - w, 1))
    y = rng.uniform(0, max(H - h, 1))
    return [x, y, w, h]


# ---------------------------------------------------------------------------- cases

def case_random():
    rng = np.random.RandomState(1)
    c = Case("random", [1, 2, 3, 7])
    for i in range(1, 31):
        c.image(i)
        for _ in range(rng.randint(0, 7)):
            cat = int(rng.choice([1, 2, 3, 7]))
            box = random_box(rng, 640, 480, 8, 300)
            c.gt(i, cat, box)
            if rng.rand() < 0.8:
                c.det(i, cat, jitter_box(rng, box, 0.08), rng.uniform(0.3, 1.0))
            if rng.rand() < 0.2:  # confused class
                c.det(i, int(rng.choice([1, 2, 3, 7])), jitter_box(rng, box, 0.1),
                      rng.uniform(0.0, 0.7))
        for _ in range(rng.randint(0, 6)):  # false positives
            c.det(i, int(rng.choice([1, 2, 3, 7])), random_box(rng, 640, 480, 5, 200),
                  rng.uniform(0.0, 0.8))
    return c


def case_crowd():
    rng = np.random.RandomState(2)
    c = Case("crowd", [1, 2])
    for i in range(1, 9):
        c.image(i)
        # A crowd region with several detections inside it, plus regular objects.
        cx, cy = rng.uniform(50, 300), rng.uniform(50, 200)
        c.gt(i, 1, [cx, cy, 250, 200], iscrowd=1, area=30000)
        for _ in range(rng.randint(1, 5)):
            c.det(i, 1, [cx + rng.uniform(0, 200), cy + rng.uniform(0, 150), 40, 40],
                  rng.uniform(0.1, 0.9))
        for _ in range(rng.randint(1, 4)):
            cat = int(rng.choice([1, 2]))
            box = random_box(rng, 640, 480, 20, 150)
            c.gt(i, cat, box)
            c.det(i, cat, jitter_box(rng, box, 0.05), rng.uniform(0.2, 1.0))
        if i % 3 == 0:  # a crowd of the other class overlapping a regular object
            b = random_box(rng, 640, 480, 60, 120)
            c.gt(i, 2, [b[0] - 10, b[1] - 10, b[2] + 20, b[3] + 20], iscrowd=1)
            c.gt(i, 2, b)
            c.det(i, 2, b, 0.6)
            c.det(i, 2, jitter_box(rng, b, 0.02), 0.7)
    return c


def case_empty_classes():
    rng = np.random.RandomState(3)
    # class 2: detections but no GT; class 3: GT but no detections; class 4: neither.
    c = Case("empty_classes", [1, 2, 3, 4])
    for i in range(1, 7):
        c.image(i)
        b = random_box(rng, 640, 480, 30, 200)
        c.gt(i, 1, b)
        c.det(i, 1, jitter_box(rng, b, 0.1), rng.uniform(0.3, 1))
        c.det(i, 2, random_box(rng, 640, 480, 30, 200), rng.uniform(0.3, 1))
        c.gt(i, 3, random_box(rng, 640, 480, 30, 200))
    return c


def case_no_detections():
    rng = np.random.RandomState(4)
    c = Case("no_detections", [1, 2])
    for i in range(1, 5):
        c.image(i)
        for _ in range(3):
            c.gt(i, int(rng.choice([1, 2])), random_box(rng, 640, 480, 10, 200))
    return c


def case_duplicates():
    rng = np.random.RandomState(5)
    c = Case("duplicates", [1, 2])
    for i in range(1, 9):
        c.image(i)
        for _ in range(rng.randint(1, 4)):
            cat = int(rng.choice([1, 2]))
            b = random_box(rng, 640, 480, 20, 200)
            c.gt(i, cat, b)
            s = rng.uniform(0.2, 1)
            for k in range(rng.randint(1, 5)):  # exact and near duplicates
                box = b if k % 2 == 0 else jitter_box(rng, b, 0.03)
                c.det(i, cat, box, s if k < 2 else rng.uniform(0.2, 1))
    return c


def case_ties():
    rng = np.random.RandomState(6)
    c = Case("ties", [1, 2])
    scores = [0.9, 0.5, 0.5, 0.3]
    for i in range(1, 13):
        c.image(i)
        for _ in range(rng.randint(1, 4)):
            cat = int(rng.choice([1, 2]))
            b = random_box(rng, 640, 480, 20, 200)
            c.gt(i, cat, b)
            if rng.rand() < 0.7:
                c.det(i, cat, jitter_box(rng, b, 0.1), float(rng.choice(scores)))
        for _ in range(rng.randint(0, 4)):
            c.det(i, int(rng.choice([1, 2])), random_box(rng, 640, 480, 20, 200),
                  float(rng.choice(scores)))
    return c


def case_tiny():
    rng = np.random.RandomState(7)
    c = Case("tiny", [1, 2])
    for i in range(1, 11):
        c.image(i)
        for _ in range(rng.randint(1, 6)):
            cat = int(rng.choice([1, 2]))
            b = random_box(rng, 640, 480, 0.5, 40)
            # The GT area field (a segmentation area) differs from w*h: pycocotools uses it.
            c.gt(i, cat, b, area=b[2] * b[3] * rng.uniform(0.5, 1.0))
            if rng.rand() < 0.8:
                c.det(i, cat, jitter_box(rng, b, 0.15), rng.uniform(0, 1))
        # Objects near the small/medium and medium/large boundaries.
        for side in [31.9, 32.0, 32.1, 95.9, 96.0, 96.1]:
            b = [rng.uniform(0, 500), rng.uniform(0, 350), side, side]
            c.gt(i, 1, b)
            c.det(i, 1, jitter_box(rng, b, 0.03), rng.uniform(0, 1))
    return c


def case_images_without_gt():
    rng = np.random.RandomState(8)
    c = Case("images_without_gt", [1, 2])
    for i in range(1, 11):
        c.image(i * 10)  # non-contiguous ids, listed out of order below
    c.images.reverse()
    for i in range(1, 11):
        if i % 2 == 0:
            b = random_box(rng, 640, 480, 20, 200)
            c.gt(i * 10, 1, b)
            c.det(i * 10, 1, jitter_box(rng, b, 0.05), rng.uniform(0.2, 1))
        else:
            for _ in range(rng.randint(0, 4)):
                c.det(i * 10, int(rng.choice([1, 2])), random_box(rng, 640, 480, 20, 200),
                      rng.uniform(0, 1))
    return c


def case_many_detections():
    rng = np.random.RandomState(9)
    c = Case("many_detections", [1, 2, 3])
    for i in range(1, 4):
        c.image(i)
        boxes = []
        for _ in range(12):
            cat = int(rng.choice([1, 2, 3]))
            b = random_box(rng, 640, 480, 10, 250)
            c.gt(i, cat, b)
            boxes.append((cat, b))
        # 150 detections in one class (the maxDets=100 cut bites), 60 in the others.
        for k in range(210):
            cat = 1 if k < 150 else int(rng.choice([2, 3]))
            same = [b for cc, b in boxes if cc == cat]
            if same and rng.rand() < 0.4:
                box = jitter_box(rng, same[rng.randint(len(same))], 0.1)
            else:
                box = random_box(rng, 640, 480, 10, 250)
            c.det(i, cat, box, rng.uniform(0, 1))
    return c


def case_iou_edges():
    # IoUs exactly at thresholds (0.5, 0.75) and at the float-rounded ones (0.9, 0.95):
    # pycocotools compares IoU >= min(t, 1-1e-10) with t from np.linspace.
    c = Case("iou_edges", [1])
    c.image(1)
    for k, (dw, dh) in enumerate([(10, 20), (10, 5), (10, 7.5), (10, 9), (10, 9.5), (10, 10)]):
        x = 20.0 * k
        c.gt(1, 1, [x, 0, 10, 10])
        c.det(1, 1, [x, 0, dw, dh], 0.9 - 0.1 * k)
    c.image(2)
    c.gt(2, 1, [0, 0, 100, 100])
    c.gt(2, 1, [0, 0, 100, 100])  # two identical GT: the later one wins IoU ties
    c.det(2, 1, [0, 0, 100, 90], 0.8)
    c.det(2, 1, [0, 0, 100, 90], 0.8)
    c.det(2, 1, [0, 0, 100, 90], 0.8)
    # IoU computes to 0.8999999999999999, the rounded np.linspace threshold, but below 0.9.
    c.image(3)
    c.gt(3, 1, [13.6, 23.7, 31.4, 33.0])
    c.det(3, 1, [13.6, 23.7, 31.4, 29.7], 0.7)
    return c


def case_ignore_order():
    # A detection overlapping a regular and an area-ignored GT: the matching loop stops at
    # the first ignored GT once it has a regular match, and dets matched to ignored GT are ignored.
    rng = np.random.RandomState(10)
    c = Case("ignore_order", [1])
    for i in range(1, 9):
        c.image(i)
        big = random_box(rng, 640, 480, 100, 200)
        c.gt(i, 1, big)
        small = [big[0] + 5, big[1] + 5, big[2] * 0.9, big[3] * 0.9]
        c.gt(i, 1, small, area=500)  # "small" by its area field
        c.det(i, 1, jitter_box(rng, big, 0.05), rng.uniform(0.5, 1))
        c.det(i, 1, jitter_box(rng, small, 0.05), rng.uniform(0.2, 1))
        c.det(i, 1, [big[0], big[1], 20, 20], rng.uniform(0, 1))  # a small FP
    # Deterministic: a regular GT then an ignored GT with a higher IoU; the loop must keep the
    # regular match (crowd-ignored here, area-ignored in 'large' on the next image).
    c.image(9)
    c.gt(9, 1, [0, 0, 100, 100])
    c.gt(9, 1, [0, 0, 100, 100], iscrowd=1)
    c.det(9, 1, [0, 0, 100, 90], 0.9)
    c.image(10)
    c.gt(10, 1, [0, 0, 100, 100])
    c.gt(10, 1, [0, 0, 100, 95], area=500)
    c.det(10, 1, [0, 0, 100, 94], 0.9)
    return c


def case_gt_id_zero():
    # pycocotools stores the matched GT id in dtMatches and tests it for truth, so a
    # detection matched to a GT with id 0 counts as a false positive. We reproduce that.
    rng = np.random.RandomState(11)
    c = Case("gt_id_zero", [1])
    for i in range(1, 5):
        c.image(i)
        for _ in range(2):
            b = random_box(rng, 640, 480, 30, 200)
            c.gt(i, 1, b, ann_id=len(c.anns))  # ids from 0
            c.det(i, 1, jitter_box(rng, b, 0.03), rng.uniform(0.2, 1))
    return c


CASES = [case_random, case_crowd, case_empty_classes, case_no_detections, case_duplicates,
         case_ties, case_tiny, case_images_without_gt, case_many_detections, case_iou_edges,
         case_ignore_order, case_gt_id_zero]


# ---------------------------------------------------------------------------- reference P/R/F1

def bb_iou(d, g, crowd):
    w = min(d[0] + d[2], g[0] + g[2]) - max(d[0], g[0])
    h = min(d[1] + d[3], g[1] + g[3]) - max(d[1], g[1])
    if w <= 0 or h <= 0:
        return 0.0
    i = w * h
    u = d[2] * d[3] if crowd else d[2] * d[3] + g[2] * g[3] - i
    return i / u


def prf(gt, dets, thr, iou_thrs):
    """Independent implementation of the P/R/F1 definition in docs/eval.md."""
    img_ids = {im["id"] for im in gt["images"]}
    cat_ids = {c["id"] for c in gt["categories"]}
    cells = {}
    for a in gt["annotations"]:
        cells.setdefault((a["image_id"], a["category_id"]), ([], []))[0].append(a)
    for d in dets:
        assert d["image_id"] in img_ids and d["category_id"] in cat_ids
        if d["score"] >= thr:
            cells.setdefault((d["image_id"], d["category_id"]), ([], []))[1].append(d)
    ps, rs, fs = [], [], []
    for t in iou_thrs:
        tp = fp = fn = 0
        for gts, ds in cells.values():
            ds = sorted(ds, key=lambda d: -d["score"])  # stable
            used = [False] * len(gts)
            for d in ds:
                best, best_iou = -1, -1.0
                for gi, g in enumerate(gts):
                    if g["iscrowd"] or used[gi]:
                        continue
                    iou = bb_iou(d["bbox"], g["bbox"], False)
                    if iou >= t and iou > best_iou:
                        best, best_iou = gi, iou
                if best >= 0:
                    used[best] = True
                    tp += 1
                elif any(g["iscrowd"] and bb_iou(d["bbox"], g["bbox"], True) >= t for g in gts):
                    pass
                else:
                    fp += 1
            fn += sum(1 for gi, g in enumerate(gts) if not g["iscrowd"] and not used[gi])
        p = tp / (tp + fp) if tp + fp else 0.0
        r = tp / (tp + fn) if tp + fn else 0.0
        f = 2 * p * r / (p + r) if p + r else 0.0
        ps.append(p)
        rs.append(r)
        fs.append(f)
    return {"score_threshold": thr, "precision": float(np.mean(ps)),
            "recall": float(np.mean(rs)), "f1": float(np.mean(fs))}


# ---------------------------------------------------------------------------- driver

def coco_from(dataset):
    coco = COCO()
    coco.dataset = dataset
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


def run_case(case):
    gt = {"images": case.images, "annotations": case.anns, "categories": case.categories}
    d = os.path.join(OUT, case.name)
    os.makedirs(d, exist_ok=True)
    gt_path, dt_path = os.path.join(d, "gt.json"), os.path.join(d, "dt.json")
    with open(gt_path, "w") as f:
        f.write('{"images": [\n' + ",\n".join(json.dumps(x) for x in gt["images"]) + "\n],\n")
        f.write('"annotations": [\n' + ",\n".join(json.dumps(x) for x in gt["annotations"]))
        f.write('\n],\n"categories": ' + json.dumps(gt["categories"]) + "}\n")
    with open(dt_path, "w") as f:
        f.write("[\n" + ",\n".join(json.dumps(x) for x in case.dets) + "\n]\n")

    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO(gt_path)
        dets = json.load(open(dt_path))
        if dets:
            coco_dt = coco_gt.loadRes(dt_path)
        else:  # loadRes([]) raises IndexError; an empty result set is still a valid input.
            coco_dt = coco_from({"images": gt["images"], "categories": gt["categories"],
                                 "annotations": []})
        ev = COCOeval(coco_gt, coco_dt, iouType="bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    prec, rec = ev.eval["precision"], ev.eval["recall"]  # [T,R,K,A,M], [T,K,A,M]

    def mean_valid(s):
        s = s[s > -1]
        return float(np.mean(s)) if s.size else -1.0

    per_class = []
    for k, cat in enumerate(ev.params.catIds):
        per_class.append({
            "category_id": int(cat),
            "ap": mean_valid(prec[:, :, k, 0, 2]),
            "ap50": mean_valid(prec[0, :, k, 0, 2]),
            "ar100": mean_valid(rec[:, k, 0, 2]),
        })
    expected = {
        "generator": "scripts/coco_parity.py",
        "pycocotools": pycocotools.__version__ if hasattr(pycocotools, "__version__") else
        "2.0 (module has no __version__)",
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "gt_sha256": hashlib.sha256(open(gt_path, "rb").read()).hexdigest(),
        "dt_sha256": hashlib.sha256(open(dt_path, "rb").read()).hexdigest(),
        "stats": [float(x) for x in ev.stats],
        "per_class": per_class,
        "prf": [prf(gt, dets, thr, [float(t) for t in ev.params.iouThrs])
                for thr in PRF_THRESHOLDS],
    }
    with open(os.path.join(d, "expected.json"), "w") as f:
        json.dump(expected, f, indent=1)
        f.write("\n")
    return expected, len(case.anns), len(case.dets)


def main():
    if not os.path.isdir("tests"):
        sys.exit("run from the repository root")
    for make in CASES:
        case = make()
        expected, n_gt, n_dt = run_case(case)
        s = expected["stats"]
        print(f"{case.name:<18} gt {n_gt:>4} dt {n_dt:>4}  AP {s[0]:.4f}  AP50 {s[1]:.4f}  "
              f"AR100 {s[8]:.4f}  F1@0.5 {expected['prf'][0]['f1']:.4f}")


if __name__ == "__main__":
    main()
