#!/usr/bin/env python3
"""Record in an exported model how its training crops were boxed.

The `crop_box` of a model's input contract (ONNX metadata `skywatch.input`)
says how the boxes its training crops were cut around relate to the objects'
own extent, `w' = scale * w + pad_px`: labels drawn with a margin give a scale
above 1 or a positive pad. skywatch crops the sky search's checks for the
model that way, whatever boxes the tracker stage reports. `train.py
--crop-box` records it at export; this script records it in a model exported
without it. Needs only the `onnx` package.

    python3 set_crop_box.py MODEL.onnx SCALE PAD_PX
"""

import json
import sys

import onnx


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__.strip().splitlines()[-1].strip())
    path = sys.argv[1]
    try:
        scale, pad = float(sys.argv[2]), float(sys.argv[3])
    except ValueError:
        sys.exit(f"scale and pad must be numbers, got {sys.argv[2]!r} {sys.argv[3]!r}")
    if not (0.1 <= scale <= 10 and -64 <= pad <= 256):
        sys.exit(f"scale {scale} must be 0.1..10 and pad {pad} -64..256")
    try:
        m = onnx.load(path)
    except Exception as e:  # a missing file or not an ONNX model
        sys.exit(f"{path}: cannot read the model: {e}")
    entry = next((e for e in m.metadata_props if e.key == "skywatch.input"), None)
    if entry is None:
        sys.exit(f"{path}: no skywatch.input metadata (not a skywatch model)")
    spec = json.loads(entry.value)
    spec["crop_box"] = {"scale": scale, "pad_px": pad}
    entry.value = json.dumps(spec)
    onnx.checker.check_model(m)
    onnx.save(m, path)
    print(f"{path}: crop_box scale {scale}, pad_px {pad}")


if __name__ == "__main__":
    main()
