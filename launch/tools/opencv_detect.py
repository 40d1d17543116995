#!/usr/bin/env python3
"""The seed-001 detection chain in OpenCV, timed on the frames skywatch wrote.

Prints JSON: chain_ms (absdiff, threshold between min and max, dilate with a 3x3
kernel `iterations = D_I`, connectedComponentsWithStats), contours_ms (the fastest
variant found: one dilation with a (2*D_I+1) square kernel, findContours +
boundingRect), opencv_version, and the chain's boxes per frame pair.
"""
import argparse
import json
import time

import cv2
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", required=True)
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--pairs", type=int, required=True)
    ap.add_argument("--dilate", type=int, default=15)
    ap.add_argument("--thresh-min", type=int, default=30)
    ap.add_argument("--thresh-max", type=int, default=255)
    ap.add_argument("--reps", type=int, default=20)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    data = np.fromfile(a.frames, dtype=np.uint8).reshape(a.pairs, 2, a.height, a.width)
    k3 = np.ones((3, 3), np.uint8)
    kbig = np.ones((2 * a.dilate + 1, 2 * a.dilate + 1), np.uint8)

    def chain(prev, curr):
        d = cv2.absdiff(prev, curr)
        m = cv2.inRange(d, a.thresh_min, a.thresh_max)
        m = cv2.dilate(m, k3, iterations=a.dilate)
        n, _, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        return [[int(s[0]), int(s[1]), int(s[2]), int(s[3])] for s in stats[1:n]]

    def contours(prev, curr):
        d = cv2.absdiff(prev, curr)
        m = cv2.inRange(d, a.thresh_min, a.thresh_max)
        m = cv2.dilate(m, kbig)
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        return [cv2.boundingRect(c) for c in cs]

    boxes = [chain(p[0], p[1]) for p in data]

    def timed(f):
        t0 = time.perf_counter()
        for _ in range(a.reps):
            for p in data:
                f(p[0], p[1])
        return (time.perf_counter() - t0) * 1e3 / (a.reps * a.pairs)

    out = {
        "opencv_version": cv2.__version__,
        "chain_ms": timed(chain),
        "contours_ms": timed(contours),
        "boxes": boxes,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
