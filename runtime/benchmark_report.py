"""The benchmark's report: Table 5 of the paper, every runtime side by side, and the two charts.

``benchmark.py`` times the configurations; this module turns its runs (one dict per
configuration, with ``end_to_end`` medians and the like, see ``runtime.timing.summarise_record``)
into the tables it prints and the charts it saves.

Example:
    >>> results["table5"] = table5(results["runs"])  # doctest: +SKIP
    >>> print(format_table5(results))  # doctest: +SKIP
"""
import numpy as np

from runtime.timing import STAGES

# Linemod-Occlusion has 8 annotated objects: the paper's multi-object case.
MULTI_OBJECT_COUNT = 8
SINGLE_OBJECT_COUNT = 1
PAPER_TABLE5_NOTE = "paper (2080 Ti GPU, phi=0): EfficientPose/EfficientDet end-to-end 1.33, 8 vs 1 object 1.047"
# The Keras variants: name -> (as built, fixed batch). The default is what inference.py runs:
# batch norms folded, one trace per batch size with the batch fixed.
DEFAULT_VARIANT = "folded-fixed"
KERAS_VARIANTS = {
    DEFAULT_VARIANT: (False, True),
    "folded-free": (False, False),
    "built-fixed": (True, True),
    "built-free": (True, False),
}
EXPORT_VARIANT = "export"


def _find(runs, model, backend, objects, precision="f32", batch_size=1, variant=None):
    for run in runs:
        default = DEFAULT_VARIANT if run["backend"] == "keras" else EXPORT_VARIANT
        if (run["model"], run["backend"], run["objects"], run["precision"], run["batch_size"]) == (
                model, backend, objects, precision, batch_size) and run["variant"] == (variant or default):
            return run
    return None


def table5(runs):
    """Table 5 rows and the ratios the paper discusses, per backend (f32, batch 1)."""
    table = {}
    for backend in sorted({r["backend"] for r in runs}):
        pose_1 = _find(runs, "EfficientPose", backend, SINGLE_OBJECT_COUNT)
        pose_8 = _find(runs, "EfficientPose", backend, MULTI_OBJECT_COUNT)
        det_1 = _find(runs, "EfficientDet", backend, SINGLE_OBJECT_COUNT)
        det_8 = _find(runs, "EfficientDet", backend, MULTI_OBJECT_COUNT)
        ratios = {}
        if pose_1 and det_1:
            ratios["pose_over_vanilla_single"] = pose_1["end_to_end"]["median"] / det_1["end_to_end"]["median"]
        if pose_8 and det_8:
            ratios["pose_over_vanilla_multi"] = pose_8["end_to_end"]["median"] / det_8["end_to_end"]["median"]
        if pose_1 and pose_8:
            ratios["pose_multi_over_single"] = pose_8["end_to_end"]["median"] / pose_1["end_to_end"]["median"]
        if pose_1:
            ratios["preprocessing_share_single"] = pose_1["preprocessing"]["median"] / pose_1["end_to_end"]["median"]
        table[backend] = {"ratios": ratios}
    return table


def side_by_side(runs, throughput_batch):
    """One row per EfficientPose (backend, precision, variant) at batch 1 and the first count timed.

    Returns:
        dict: ``rows`` (median/min/max end to end, images/s at batch 1 and in throughput mode,
        detections, threads used) and ``keras_ratios`` (free over fixed batch, as built over folded).
    """
    batch_one = [r for r in runs if r["model"] == "EfficientPose" and r["batch_size"] == 1]
    if not batch_one:
        return {"rows": [], "keras_ratios": {}}
    objects = batch_one[0]["objects"]
    rows = []
    for run in (r for r in batch_one if r["objects"] == objects):
        throughput = next((r for r in runs if r["model"] == "EfficientPose" and r["batch_size"] == throughput_batch
                           and (r["backend"], r["precision"], r["variant"], r["objects"]) ==
                           (run["backend"], run["precision"], run["variant"], objects)), None) if throughput_batch > 1 else None
        rows.append({"backend": run["backend"], "precision": run["precision"], "variant": run["variant"],
                     "objects": objects, **{key: run["end_to_end"][key] for key in ("median", "min", "max")},
                     "images_per_s_batch1": run["images_per_s"],
                     "images_per_s_throughput": throughput["images_per_s"] if throughput else None,
                     "detections": run["detections"], "threads_used": run["threads_used"]})
    medians = {row["variant"]: row["median"] for row in rows if row["backend"] == "keras" and row["precision"] == "f32"}
    ratios = {}
    for slow, fast, name in (("folded-free", DEFAULT_VARIANT, "folded_free_over_fixed_batch"),
                             ("built-free", "built-fixed", "as_built_free_over_fixed_batch"),
                             ("built-fixed", DEFAULT_VARIANT, "as_built_over_folded_fixed_batch")):
        if slow in medians and fast in medians:
            ratios[name] = medians[slow] / medians[fast]
    return {"rows": rows, "keras_ratios": ratios}


def format_side_by_side(results):
    """The printed side-by-side table, the runtimes' thread settings, the unavailable pairs and the Keras ratios."""
    block, settings = results["side_by_side"], results["settings"]
    if not block["rows"]:
        return ""
    batch = settings["throughput_batch"]
    lines = [(f"\nSide by side, EfficientPose, {block['rows'][0]['objects']} object(s), one interleaved run, "
             f"{settings['runs']} runs, --threads {settings['threads'] or 'default'} (end to end ms, 640x480 in, poses out)"),
             (f"{'backend':12s}{'precision':10s}{'variant':14s}{'median':>8s}{'min':>8s}{'max':>8s}"
             f"{'img/s b1':>10s}{f'img/s b{batch}':>10s}  detections")]
    for row in block["rows"]:
        throughput = f"{row['images_per_s_throughput']:10.1f}" if row["images_per_s_throughput"] else f"{'-':>10s}"
        lines.append(f"{row['backend']:12s}{row['precision']:10s}{row['variant']:14s}{row['median']:8.1f}"
                     f"{row['min']:8.1f}{row['max']:8.1f}{row['images_per_s_batch1']:10.1f}{throughput}  {row['detections']}")
    for missing in results.get("unavailable", []):
        lines.append(f"{missing['backend']:12s}{missing['precision']:10s}not available: {missing['reason']}")
    lines.append("thread settings each runtime reported it used:")
    seen = set()
    for row in block["rows"]:
        text = ", ".join(f"{key}={value}" for key, value in row["threads_used"].items())
        if (row["backend"], row["precision"], text) not in seen:
            seen.add((row["backend"], row["precision"], text))
            lines.append(f"  {row['backend']} {row['precision']}: {text}")
        used = row["threads_used"].get("ov_inference_precision")
        if row["precision"] == "bf16" and used not in (None, "bf16"):
            lines.append(f"  note: OpenVINO ran the bf16 row in {used}: this CPU has no bf16 arithmetic (AVX512-BF16/AMX)")
    for name, value in block["keras_ratios"].items():
        lines.append(f"  keras {name.replace('_', ' ')}: {value:.3f}x")
    return "\n".join(lines)


def format_table5(results):
    """The printed Table 5: one block per backend."""
    lines = []
    for backend, block in results["table5"].items():
        lines.append(f"\nTable 5 layout, backend {backend} (median [min, max] ms over {results['settings']['runs']} runs)")
        lines.append(f"{'model':14s}{'objects':>8s}  {'preprocessing':>22s}  {'network':>24s}  {'end to end':>24s}  {'FPS':>6s}")
        for model_name in ("EfficientPose", "EfficientDet"):
            for count in (SINGLE_OBJECT_COUNT, MULTI_OBJECT_COUNT):
                entry = _find(results["runs"], model_name, backend, count)
                if entry is None:
                    continue
                cells = [f"{entry[s]['median']:7.1f} [{entry[s]['min']:6.1f},{entry[s]['max']:6.1f}]"
                         for s in STAGES]
                lines.append(f"{model_name:14s}{count:>8d}  {cells[0]:>22s}  {cells[1]:>24s}  {cells[2]:>24s}  {entry['fps']:6.1f}")
        for name, value in block["ratios"].items():
            lines.append(f"  {name}: {value:.3f}")
    lines.append(PAPER_TABLE5_NOTE)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Charts
# --------------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(results):
    machine = results["machine"]
    return (f"phi={results['settings']['phi']}, {machine['cpu'][:40]}, "
            f"{machine['threads_requested'] or 'all'} threads")


def save_plot(results, path):
    """End to end (median, min-max bars) against the number of objects, one line per model/backend (f32)."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(6.4, 4.2))
    for model_name, backend in sorted({(r["model"], r["backend"]) for r in results["runs"]}):
        entries = [_find(results["runs"], model_name, backend, count) for count in range(1, MULTI_OBJECT_COUNT + 1)]
        entries = [entry for entry in entries if entry]
        if not entries:
            continue
        medians = np.array([r["end_to_end"]["median"] for r in entries])
        low = medians - np.array([r["end_to_end"]["min"] for r in entries])
        high = np.array([r["end_to_end"]["max"] for r in entries]) - medians
        axis.errorbar([r["objects"] for r in entries], medians, yerr=[low, high], marker="o", capsize=3,
                      label=f"{model_name} ({backend})")
    axis.set_xlabel("objects per image")
    axis.set_ylabel("end-to-end time per image [ms]")
    axis.set_title(_title(results), fontsize=9)
    axis.set_xticks(range(1, MULTI_OBJECT_COUNT + 1))
    axis.set_ylim(bottom=0)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def save_side_by_side_plot(results, path):
    """Bar chart: end to end at batch 1 (median, min-max whiskers) and images/s, one bar per runtime row."""
    rows = results["side_by_side"]["rows"]
    plt = _pyplot()
    figure, (latency, throughput) = plt.subplots(1, 2, figsize=(10, 0.45 * len(rows) + 1.6), sharey=True)
    labels = [f"{r['backend']} {r['precision']}" + ("" if r["variant"] in (DEFAULT_VARIANT, EXPORT_VARIANT)
                                                    else f" ({r['variant']})") for r in rows]
    positions = np.arange(len(rows))
    medians = np.array([r["median"] for r in rows])
    whiskers = [medians - [r["min"] for r in rows], np.array([r["max"] for r in rows]) - medians]
    latency.barh(positions, medians, xerr=whiskers, capsize=3, color="tab:blue")
    latency.set_yticks(positions, labels, fontsize=8)
    latency.invert_yaxis()
    latency.set_xlabel("end to end, batch 1 [ms] (median, min-max)")
    batch = results["settings"]["throughput_batch"]
    height = 0.4
    throughput.barh(positions - height / 2, [r["images_per_s_batch1"] for r in rows], height, label="batch 1")
    throughput.barh(positions + height / 2, [r["images_per_s_throughput"] or 0 for r in rows], height,
                    label=f"batch {batch}")
    throughput.set_xlabel("images/s")
    throughput.legend(fontsize=8)
    for axis in (latency, throughput):
        axis.grid(alpha=0.3, axis="x")
    figure.suptitle(_title(results), fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
