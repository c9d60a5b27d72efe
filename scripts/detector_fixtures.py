#!/usr/bin/env python3
"""Reference values for the detector's geometric kernels, from torchvision (dev only).

Writes tests/fixtures/detector/*.json, which the Rust tests compare against without Python:
  roi_align.json   torchvision.ops.roi_align forward and input gradients (aligned=True,
                   sampling_ratio 2, plus a few other settings), random feature maps and RoIs,
                   including RoIs that leave the map and degenerate ones.
  nms.json         torchvision.ops.nms and batched_nms on random boxes (with ties and
                   near-duplicates).
  box_coder.json   torchvision's detection BoxCoder encode/decode (weights 1,1,1,1 and
                   10,10,5,5), including the dw/dh clamp at log(1000/16).
  anchors.json     torchvision's AnchorGenerator for one feature level.

Needs torch + torchvision (CPU is enough), e.g. in a throw-away venv:
  python3 -m venv /work/.torchpy && /work/.torchpy/bin/pip install torch torchvision
  /work/.torchpy/bin/python scripts/detector_fixtures.py
"""

import json
import math
import os
import sys

import torch
import torchvision
from torchvision.models.detection._utils import BoxCoder
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.image_list import ImageList
from torchvision.ops import batched_nms, nms, roi_align

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "detector")


def flat(t):
    return [float(v) for v in t.detach().reshape(-1).tolist()]


def rand_rois(g, n, h, w, scale, batch):
    """RoIs in image coordinates; some leave the map, some are tiny or inverted."""
    rois = []
    for i in range(n):
        b = int(torch.randint(0, batch, (1,), generator=g))
        cx = float(torch.rand(1, generator=g)) * (w + 4) / scale - 2 / scale
        cy = float(torch.rand(1, generator=g)) * (h + 4) / scale - 2 / scale
        bw = float(torch.rand(1, generator=g)) * w * 0.8 / scale + 0.1
        bh = float(torch.rand(1, generator=g)) * h * 0.8 / scale + 0.1
        if i % 7 == 3:
            bw, bh = 0.2 / scale, 0.3 / scale  # smaller than one bin
        if i % 11 == 5:
            bw = -bw  # inverted: torchvision clamps the size to >= 0 only when aligned=False
        rois.append([b, cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])
    return torch.tensor(rois, dtype=torch.float64)


def roi_align_cases():
    g = torch.Generator().manual_seed(1234)
    settings = [
        # (batch, channels, h, w, n_rois, scale, out_h, out_w, sampling_ratio, aligned)
        (1, 3, 8, 10, 12, 1.0, 2, 2, 2, True),
        (2, 4, 12, 9, 20, 0.5, 3, 3, 2, True),
        (1, 5, 16, 20, 16, 1.0 / 16, 7, 7, 2, True),
        (2, 3, 7, 11, 14, 0.25, 4, 5, 2, True),
        (1, 2, 9, 9, 10, 1.0, 3, 3, 1, True),
        (1, 3, 10, 8, 10, 0.5, 2, 3, 2, False),
        (1, 2, 6, 7, 8, 1.0, 3, 2, 0, True),
    ]
    cases = []
    for (b, c, h, w, n, scale, oh, ow, sr, aligned) in settings:
        x = torch.randn(b, c, h, w, generator=g, dtype=torch.float64, requires_grad=True)
        rois = rand_rois(g, n, h, w, scale, b)
        y = roi_align(x, rois, (oh, ow), spatial_scale=scale, sampling_ratio=sr, aligned=aligned)
        gy = torch.randn(y.shape, generator=g, dtype=torch.float64)
        (gx,) = torch.autograd.grad(y, x, gy)
        cases.append(
            {
                "batch": b,
                "channels": c,
                "height": h,
                "width": w,
                "spatial_scale": scale,
                "output_size": [oh, ow],
                "sampling_ratio": sr,
                "aligned": aligned,
                "input_nchw": flat(x),
                "rois": [[float(v) for v in r] for r in rois.tolist()],
                "output_rchw": flat(y),
                "grad_output_rchw": flat(gy),
                "grad_input_nchw": flat(gx),
            }
        )
    return cases


def nms_cases():
    g = torch.Generator().manual_seed(99)
    cases = []
    for n, thr, k in [(30, 0.5, 1), (200, 0.7, 1), (120, 0.3, 4), (60, 0.5, 3)]:
        xy = torch.rand(n, 2, generator=g) * 200
        wh = torch.rand(n, 2, generator=g) * 60 + 2
        boxes = torch.cat([xy, xy + wh], 1)
        # near-duplicates of earlier boxes so suppression really happens
        for i in range(0, n, 5):
            j = int(torch.randint(0, n, (1,), generator=g))
            boxes[i] = boxes[j] + torch.randn(4, generator=g) * 2
        boxes[:, 2:] = torch.maximum(boxes[:, 2:], boxes[:, :2] + 0.5)
        scores = torch.rand(n, generator=g)
        scores[3] = scores[7]  # a tie: torchvision keeps the lower index first (stable sort)
        idxs = torch.randint(0, k, (n,), generator=g)
        keep = nms(boxes, scores, thr) if k == 1 else batched_nms(boxes, scores, idxs, thr)
        cases.append(
            {
                "boxes": [[float(v) for v in b] for b in boxes.tolist()],
                "scores": [float(s) for s in scores.tolist()],
                "classes": [int(i) for i in idxs.tolist()],
                "iou_threshold": thr,
                "keep": [int(i) for i in keep.tolist()],
            }
        )
    return cases


def box_coder_cases():
    g = torch.Generator().manual_seed(7)
    cases = []
    for weights in [(1.0, 1.0, 1.0, 1.0), (10.0, 10.0, 5.0, 5.0)]:
        coder = BoxCoder(weights)
        n = 25
        xy = torch.rand(n, 2, generator=g) * 300
        wh = torch.rand(n, 2, generator=g) * 100 + 4
        anchors = torch.cat([xy, xy + wh], 1)
        gxy = xy + torch.randn(n, 2, generator=g) * 10
        gwh = wh * torch.exp(torch.randn(n, 2, generator=g) * 0.4)
        gt = torch.cat([gxy, gxy + gwh], 1)
        deltas = coder.encode_single(gt, anchors)
        rand_deltas = torch.randn(n, 4, generator=g) * 0.5
        rand_deltas[0, 2] = 8.0  # beyond the clamp
        rand_deltas[1, 3] = -9.0
        decoded = coder.decode_single(rand_deltas, anchors)
        cases.append(
            {
                "weights": list(weights),
                "anchors": [[float(v) for v in b] for b in anchors.tolist()],
                "gt": [[float(v) for v in b] for b in gt.tolist()],
                "encoded": [[float(v) for v in b] for b in deltas.tolist()],
                "deltas": [[float(v) for v in b] for b in rand_deltas.tolist()],
                "decoded": [[float(v) for v in b] for b in decoded.tolist()],
            }
        )
    return cases


def anchor_cases():
    cases = []
    for sizes, ratios, (ih, iw), (fh, fw) in [
        ((32, 64, 128, 256), (0.5, 1.0, 2.0), (480, 640), (30, 40)),
        ((48, 96), (0.5, 1.0, 2.0), (64, 96), (4, 6)),
    ]:
        gen = AnchorGenerator(sizes=(sizes,), aspect_ratios=(ratios,))
        images = ImageList(torch.zeros(1, 3, ih, iw), [(ih, iw)])
        feats = [torch.zeros(1, 1, fh, fw)]
        anchors = gen(images, feats)[0]
        cases.append(
            {
                "sizes": list(sizes),
                "aspect_ratios": list(ratios),
                "image_size": [ih, iw],
                "feature_size": [fh, fw],
                "anchors": [[float(v) for v in b] for b in anchors.tolist()],
            }
        )
    return cases


def main():
    os.makedirs(OUT, exist_ok=True)
    meta = {"torch": torch.__version__, "torchvision": torchvision.__version__,
            "generator": "scripts/detector_fixtures.py"}
    for name, cases in [
        ("roi_align", roi_align_cases()),
        ("nms", nms_cases()),
        ("box_coder", box_coder_cases()),
        ("anchors", anchor_cases()),
    ]:
        path = os.path.join(OUT, f"{name}.json")
        with open(path, "w") as f:
            json.dump({"meta": meta, "cases": cases}, f, separators=(",", ":"))
        print(f"{path}: {len(cases)} cases, {os.path.getsize(path)} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
