"""The benchmark's timing: its input image, interleaved timing of every configuration, and the machine.

Every configuration runs the path inference.py times (image in, poses out), one after the
other in each round (:func:`time_interleaved`), so that a drift of the machine is shared by all of
them; :func:`summarise_record` turns a configuration's times into medians and images/s.

Example:
    >>> records = time_interleaved({"keras": predictor}, benchmark_image(), LINEMOD_CAMERA, runs=30, warmup=5)  # doctest: +SKIP
    >>> summarise_record(records["keras"])["end_to_end"]["median"]  # doctest: +SKIP
"""
import contextlib
import os
import platform

import cv2
import numpy as np

from core import geometry
from runtime.prediction import timed_prediction
from runtime.predictors import tensorflow_thread_settings

# The benchmark's camera: Linemod's (docs/CONVENTIONS.md); its translations are in mm, as Linemod's.
LINEMOD_CAMERA = geometry.LINEMOD_CAMERA_MATRIX
BENCHMARK_TRANSLATION_SCALE = geometry.DEFAULT_TRANSLATION_SCALE
STAGES = ("preprocessing", "network", "end_to_end")
# The paper's Table 5 times 640x480 images (Linemod's size).
IMAGE_HEIGHT, IMAGE_WIDTH = 480, 640


def benchmark_image(path=None, seed=0):
    """A decoded 640x480 RGB image: ``path`` resized to 640x480, or reproducible noise."""
    if path is None:
        return np.random.default_rng(seed).integers(0, 256, (IMAGE_HEIGHT, IMAGE_WIDTH, 3), dtype=np.uint8)
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"--image {path}: unreadable image")
    if bgr.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH):
        bgr = cv2.resize(bgr, (IMAGE_WIDTH, IMAGE_HEIGHT), interpolation=cv2.INTER_LINEAR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def timed_batch(predictor, image_rgb, camera_matrix, batch_size=1, translation_scale=BENCHMARK_TRANSLATION_SCALE):
    """``batch_size`` copies of one image in, poses out, through inference.py's timed path
    (``runtime.prediction.timed_prediction``).

    Returns:
        tuple[tuple[float, float, float], list[int]]: (preprocessing, network, end to end) in ms,
        and the number of poses per image.
    """
    detections, seconds = timed_prediction(predictor, [image_rgb] * batch_size, [camera_matrix] * batch_size,
                                           translation_scale)
    return tuple(1000.0 * value for value in seconds), [len(found["scores"]) for found in detections]


def time_interleaved(predictors, image_rgb, camera_matrix, runs, warmup, batch_sizes=None,
                     translation_scale=BENCHMARK_TRANSLATION_SCALE):
    """Times preprocessing, network and end to end, interleaving the configurations.

    Every predictor gets ``warmup`` untimed runs; then each of the ``runs`` rounds runs every
    predictor once, so that a slow drift of the machine (other load, clock changes) is shared by
    all configurations instead of biasing whichever ran last.

    Args:
        predictors (dict[Hashable, runtime.Predictor]): the configurations.
        image_rgb (np.ndarray): (H, W, 3) RGB uint8, already decoded.
        camera_matrix (np.ndarray): (3, 3).
        runs (int): timed rounds.
        warmup (int): untimed runs per predictor first.
        batch_sizes (dict[Hashable, int] | None): images per call of each configuration
            (default 1): the same image repeated, for throughput.
        translation_scale (float): as in training.

    Returns:
        dict: per key, ``preprocessing``, ``network``, ``end_to_end`` lists of ms per call,
        ``batch_size``, and ``detections`` (the poses per image of every timed call, flattened).
    """
    batch_sizes = {key: (batch_sizes or {}).get(key, 1) for key in predictors}
    records = {key: {**{stage: [] for stage in STAGES}, "detections": [], "batch_size": batch_sizes[key]}
               for key in predictors}
    for key, predictor in predictors.items():
        for _ in range(warmup):
            timed_batch(predictor, image_rgb, camera_matrix, batch_sizes[key], translation_scale)
    for _ in range(runs):
        for key, predictor in predictors.items():
            times, counts = timed_batch(predictor, image_rgb, camera_matrix, batch_sizes[key], translation_scale)
            for stage, value in zip(STAGES, times):
                records[key][stage].append(value)
            records[key]["detections"].extend(counts)
    return records


def summarise(values):
    """Median, min and max of a list of ms."""
    values = np.asarray(values, np.float64)
    return {"median": float(np.median(values)), "min": float(values.min()), "max": float(values.max())}


def summarise_record(record):
    """Per-stage summaries, images/s and FPS from the median end to end, and the detection counts."""
    summary = {stage: summarise(record[stage]) for stage in STAGES}
    batch_size = record.get("batch_size", 1)
    summary["images_per_s"] = 1000.0 * batch_size / summary["end_to_end"]["median"]
    summary["fps"] = summary["images_per_s"]
    summary["batch_size"] = batch_size
    summary["detections"] = sorted(set(record["detections"]))
    summary["runs"] = len(record["end_to_end"])
    return summary


def cpu_model():
    """The CPU model name from /proc/cpuinfo (or platform's), and the usable core count."""
    name = platform.processor() or platform.machine()
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8") as file:
        for line in file:
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return name, cores


def machine_description(threads):
    """CPU (or GPU), cores, thread settings and library versions, as a dict."""
    name, cores = cpu_model()
    description = {
        "cpu": name,
        "usable_cores": cores,
        "threads_requested": threads,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "python": platform.python_version(),
    }
    try:
        import tensorflow as tf

        description["tensorflow"] = tf.__version__
        description.update(tensorflow_thread_settings())
        description["gpus"] = [device.name for device in tf.config.list_physical_devices("GPU")]
    except ImportError:
        pass
    for module in ("onnxruntime", "openvino"):
        with contextlib.suppress(ImportError):
            description[module] = __import__(module).__version__
    return description
