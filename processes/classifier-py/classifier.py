"""skywatch classifier stage in Python: a drop-in for the Rust `classifier`.

It speaks only the contract (`shared/contract`): it subscribes to the snapshot
service (`skywatch/<ns>/snapshots`, gray crops with a `SnapshotHeader`), runs the
ONNX model of `[classifier] model` with ONNX Runtime's Python package, and
publishes one `ClassResult` per snapshot on `skywatch/<ns>/classes`, notifying
the paired event service. It writes its counters to `stats/classifier.<pid>.json`
like every stage, which is how the launcher sees it is ready.

Select it in a pipeline configuration:

    [stages]
    classifier = "processes/classifier-py/classifier"

The launcher passes the same arguments as to the built-in stage. Exit codes:
3 when the model cannot be used (the launcher does not restart it), 2 on other
errors.
"""

import argparse
import ctypes
import json
import os
import sys
import time
import tomllib

import numpy as np
import onnxruntime as ort
import iceoryx2 as iox2

MAX_CAMERAS = 16
MAX_SNAPSHOT_DIM = 512
NUM_CLASSES = 4
CLASSES = ["aircraft", "drone", "bird", "cloud"]
METADATA_KEY = "skywatch.input"
EXIT_UNUSABLE = 3


class SnapshotHeader(ctypes.Structure):
    """`skywatch_contract::SnapshotHeader` (repr(C))."""

    _fields_ = [
        ("camera", ctypes.c_uint32),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
        ("local_id", ctypes.c_uint64),
        ("sequence", ctypes.c_uint64),
        ("capture_mono_ns", ctypes.c_uint64),
        ("crop_x", ctypes.c_float),
        ("crop_y", ctypes.c_float),
        ("crop_w", ctypes.c_float),
        ("crop_h", ctypes.c_float),
        ("box_x", ctypes.c_float),
        ("box_y", ctypes.c_float),
        ("box_w", ctypes.c_float),
        ("box_h", ctypes.c_float),
    ]

    @staticmethod
    def type_name():
        return "skywatch::SnapshotHeader"


class ClassResult(ctypes.Structure):
    """`skywatch_contract::ClassResult` (repr(C))."""

    _fields_ = [
        ("camera", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
        ("local_id", ctypes.c_uint64),
        ("sequence", ctypes.c_uint64),
        ("capture_mono_ns", ctypes.c_uint64),
        ("probs", ctypes.c_float * NUM_CLASSES),
        ("inference_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name():
        return "skywatch::ClassResult"


def log(msg):
    print(f"classifier-py: {msg}", file=sys.stderr, flush=True)


class Unusable(Exception):
    """The model or its contract cannot be used."""


class Model:
    """An ONNX model with the input contract in its metadata."""

    def __init__(self, path, threads, max_batch):
        if not os.path.exists(path):
            raise Unusable(f"{path}: no such model file")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.enable_cpu_mem_arena = False
        opts.enable_mem_pattern = False
        try:
            self.session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # ONNX Runtime raises its own types
            raise Unusable(f"{path}: {e}") from e
        meta = self.session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)
        if meta is None:
            raise Unusable(f"{path}: no '{METADATA_KEY}' metadata")
        spec = json.loads(meta)
        self.w, self.h, self.c = spec["width"], spec["height"], spec["channels"]
        self.nchw = spec["layout"] == "nchw"
        self.mean = np.array(spec["mean"], dtype=np.float32)
        self.std = np.array(spec["std"], dtype=np.float32)
        self.logits = spec["output"] == "logits"
        if sorted(spec["classes"]) != sorted(CLASSES):
            raise Unusable(f"{path}: classes {spec['classes']}")
        # Output index -> class index of the contract.
        self.class_map = [CLASSES.index(n) for n in spec["classes"]]
        self.input_name = self.session.get_inputs()[0].name
        self.max_batch = max_batch
        self.description = spec.get("description", "")

    def _axis(self, src, dst):
        # Bilinear sampling positions, pixel centres aligned (align_corners=False).
        scale = src / dst
        s = np.maximum((np.arange(dst, dtype=np.float32) + 0.5) * scale - 0.5, 0.0)
        i0 = np.minimum(s.astype(np.int64), src - 1)
        i1 = np.minimum(i0 + 1, src - 1)
        return i0, i1, (s - i0).astype(np.float32)

    def preprocess(self, crop):
        ch, cw = crop.shape
        y0, y1, fy = self._axis(ch, self.h)
        x0, x1, fx = self._axis(cw, self.w)
        g = crop.astype(np.float32)
        top = g[y0][:, x0] + (g[y0][:, x1] - g[y0][:, x0]) * fx
        bot = g[y1][:, x0] + (g[y1][:, x1] - g[y1][:, x0]) * fx
        v = (top + (bot - top) * fy[:, None]) / 255.0
        planes = [(v - self.mean[k]) / self.std[k] for k in range(self.c)]
        return np.stack(planes, axis=0 if self.nchw else -1)

    def classify(self, crops):
        x = np.stack([self.preprocess(c) for c in crops]).astype(np.float32)
        out = self.session.run(None, {self.input_name: x})[0][:, :NUM_CLASSES]
        if self.logits:
            e = np.exp(out - out.max(axis=1, keepdims=True))
            out = e / e.sum(axis=1, keepdims=True)
        probs = np.zeros((len(crops), NUM_CLASSES), dtype=np.float32)
        for out_i, ci in enumerate(self.class_map):
            probs[:, ci] = out[:, out_i]
        return probs


def repo_file(path):
    """A relative path: the working folder, then the project folder."""
    if os.path.isabs(path) or os.path.exists(path):
        return path
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return os.path.join(root, path)


class Stats:
    """`stats/classifier.<pid>.json`, written atomically."""

    def __init__(self, run_dir, generation):
        self.path = os.path.join(run_dir, "stats", f"classifier.{os.getpid()}.json")
        self.data = {
            "stage": "classifier",
            "pid": os.getpid(),
            "generation": generation,
            "started_mono_ns": time.monotonic_ns(),
            "updated_mono_ns": time.monotonic_ns(),
            "counters": {},
            "notes": {"implementation": "python"},
        }

    def save(self, **counters):
        self.data["counters"].update(counters)
        self.data["updated_mono_ns"] = time.monotonic_ns()
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(self.data, f)
        os.replace(tmp, self.path)


def open_services(node, ns):
    """The snapshot and class services with the contract's QoS (`services.rs`)."""
    snaps = (
        node.service_builder(iox2.ServiceName.new(f"skywatch/{ns}/snapshots"))
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .user_header(SnapshotHeader)
        .enable_safe_overflow(True)
        .subscriber_max_buffer_size(16)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .max_subscribers(3)
        .max_publishers(MAX_CAMERAS * 2)
        .max_nodes(MAX_CAMERAS * 2 + 8)
        .open_or_create()
    )
    classes = (
        node.service_builder(iox2.ServiceName.new(f"skywatch/{ns}/classes"))
        .publish_subscribe(ClassResult)
        .enable_safe_overflow(True)
        .subscriber_max_buffer_size(64)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .max_subscribers(MAX_CAMERAS + 6)
        .max_publishers(4)
        .max_nodes(MAX_CAMERAS + 12)
        .open_or_create()
    )

    def event(name):
        return (
            node.service_builder(iox2.ServiceName.new(name))
            .event()
            .max_notifiers(MAX_CAMERAS * 2)
            .max_listeners(16)
            .max_nodes(MAX_CAMERAS * 2 + 12)
            .disable_notifier_created_event()
            .disable_notifier_dropped_event()
            .disable_notifier_dead_event()
            .open_or_create()
        )

    return snaps, classes, event(f"skywatch/{ns}/snapshots"), event(f"skywatch/{ns}/classes")


def read_pgm(path):
    """A binary 8-bit PGM (P5) as a (height, width) array."""
    with open(path, "rb") as f:
        data = f.read()
    parts, pos = [], 0
    while len(parts) < 4:
        while data[pos:pos + 1].isspace():
            pos += 1
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        parts.append(data[pos:end])
        pos = end
    if parts[0] != b"P5" or int(parts[3]) != 255:
        raise ValueError(f"{path}: not an 8-bit binary PGM")
    w, h = int(parts[1]), int(parts[2])
    return np.frombuffer(data[pos + 1:pos + 1 + w * h], dtype=np.uint8).reshape(h, w)


def classify_files(model_path, files):
    """Prints the class probabilities of each crop file, one JSON line each."""
    model = Model(repo_file(model_path), 1, 8)
    for f in files:
        print(json.dumps([round(float(p), 6) for p in model.classify([read_pgm(f)])[0]]))
    return 0


def main():
    p = argparse.ArgumentParser(description="skywatch classifier stage (Python)")
    p.add_argument("--classify", nargs="+", metavar="PGM",
                   help="classify these crops with --model and print the probabilities; no pipeline")
    p.add_argument("--model", default="processes/classifier/model/skywatch-cls.onnx")
    p.add_argument("--config")
    p.add_argument("--run-dir")
    p.add_argument("--namespace")
    p.add_argument("--start-mono-ns", type=int, default=0)
    p.add_argument("--generation", type=int, default=0)
    p.add_argument("--parent-pid", type=int)
    p.add_argument("--camera", type=int)
    a = p.parse_args()
    if a.classify:
        return classify_files(a.model, a.classify)
    if not (a.config and a.run_dir and a.namespace):
        p.error("--config, --run-dir and --namespace are needed to run as a stage")

    with open(a.config, "rb") as f:
        cfg = tomllib.load(f).get("classifier", {})
    model_path = repo_file(cfg.get("model", "processes/classifier/model/skywatch-cls.onnx"))
    threads = int(cfg.get("threads", 1))
    max_batch = int(cfg.get("max_batch", 8))
    nice = int(cfg.get("nice", 10))
    if nice > 0:
        os.nice(nice)
    try:
        model = Model(model_path, threads, max_batch)
    except Unusable as e:
        log(str(e))
        return EXIT_UNUSABLE
    log(f"{model_path} loaded ({model.w}x{model.h}x{model.c}, batch {max_batch}): {model.description}")

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(f"skywatch-{a.namespace}-classifier"))
        .create(iox2.ServiceType.Ipc)
    )
    snaps, classes, snap_ev, class_ev = open_services(node, a.namespace)
    subscriber = snaps.subscriber_builder().create()
    publisher = classes.publisher_builder().create()
    listener = snap_ev.listener_builder().create()
    notifier = class_ev.notifier_builder().create()

    stats = Stats(a.run_dir, a.generation)
    counters = {"snapshots_classified": 0, "batches": 0, "bad_snapshots": 0, "inference_ns": 0}
    stats.save(**counters)

    waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
    guard = waitset.attach_notification(listener)
    tick = waitset.attach_interval(iox2.Duration.from_millis(500))
    parent = a.parent_pid

    while True:
        triggers, result = waitset.wait_and_process()
        if result in (iox2.WaitSetRunResult.Interrupt, iox2.WaitSetRunResult.TerminationRequest):
            break
        if parent is not None and os.getppid() != parent:
            break
        for t in triggers:
            if t.has_event_from(guard):
                listener.try_wait()
                drain(subscriber, publisher, notifier, model, counters)
            if t.has_event_from(tick):
                stats.save(**counters)
    stats.save(**counters)
    log(f"{counters['snapshots_classified']} snapshots classified in {counters['batches']} batches")
    return 0


def drain(subscriber, publisher, notifier, model, counters):
    """Classifies every pending snapshot, in batches."""
    while True:
        batch, headers = [], []
        while len(batch) < model.max_batch:
            sample = subscriber.receive()
            if sample is None:
                break
            h = sample.user_header().contents
            n = h.width * h.height
            ok = (
                h.camera < MAX_CAMERAS
                and 0 < h.width <= MAX_SNAPSHOT_DIM
                and 0 < h.height <= MAX_SNAPSHOT_DIM
                and sample.payload().len() >= n
            )
            if not ok:
                counters["bad_snapshots"] += 1
                continue
            px = ctypes.string_at(sample.payload_ptr, n)
            batch.append(np.frombuffer(px, dtype=np.uint8).reshape(h.height, h.width))
            headers.append((h.camera, h.local_id, h.sequence, h.capture_mono_ns))
            del sample
        if not batch:
            return
        t0 = time.monotonic_ns()
        probs = model.classify(batch)
        per = (time.monotonic_ns() - t0) // len(batch)
        counters["batches"] += 1
        counters["inference_ns"] += per * len(batch)
        for (camera, local_id, sequence, capture), pr in zip(headers, probs):
            r = ClassResult(camera=camera, local_id=local_id, sequence=sequence,
                            capture_mono_ns=capture, inference_ns=per)
            for k in range(NUM_CLASSES):
                r.probs[k] = float(pr[k])
            publisher.send_copy(r)
            counters["snapshots_classified"] += 1
        notifier.notify()


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception as e:  # a clear last word in the stage log
        log(f"error: {e!r}")
        sys.exit(2)
