"""The evaluation's report: the paper's tables, every number as JSON, the accuracy curve as a PNG.

Everything here takes the results of :func:`eval.evaluator.evaluate_predictions` and the
:class:`eval.evaluator.ObjectInfo` per label; evaluate.py prints and writes what it returns.

Example:
    >>> print(paper_table(results, objects))  # doctest: +SKIP
    Method        |    ape |    can | Average
"""
import math

import numpy as np

from eval import evaluator

# Thresholds of the accuracy-versus-threshold plot, as fractions of the diameter.
PLOT_THRESHOLDS = np.linspace(0.0, 0.5, 101)


def _percent(value):
    return "   -  " if value is None or not math.isfinite(value) else f"{100.0 * value:6.2f}"


def _mean_std(mean, std):
    if not math.isfinite(mean):
        return "      -      "
    return f"{mean:6.1f} ± {std:5.1f}"


def _object_label(info):
    name = info.name + ("*" if info.symmetric else "")
    return name if info.object_id is None else f"{info.object_id:02d} {name}"


def paper_table(results, objects):
    """ADD(-S) in % with objects as columns, as the paper's Table 2 / Table 3 (symmetric: ``*``)."""
    labels = [label for label, summary in results["per_object"].items() if summary[evaluator.NUM_INSTANCES_KEY]]
    names = [objects[label].name + ("*" if objects[label].symmetric else "") for label in labels] + ["Average"]
    values = [results["per_object"][label][evaluator.MIXED_ADD_KEY] for label in labels]
    values.append(results["average"][evaluator.MIXED_ADD_KEY])
    widths = [max(len(name), 6) for name in names]
    header = "Method        | " + " | ".join(name.rjust(width) for name, width in zip(names, widths))
    row = "ADD(-S) [%]   | " + " | ".join(_percent(value).strip().rjust(width) for value, width in zip(values, widths))
    return "\n".join([header, "-" * len(header), row])


def metrics_table(results, objects):
    """One row per object with every metric, then the average."""
    header = (
        f"{'Object':<18} {'ADD(-S)':>7} {'ADD':>7} {'ADD-S':>7} {'2D-5px':>7} {'5cm5°':>7} {'AP':>7} "
        f"{'t error [mm]':>15} {'R error [°]':>15} {'ADD(-S) dist [mm]':>17} {'detected':>9}"
    )
    lines = [header, "-" * len(header)]
    rows = [(_object_label(objects[label]), summary) for label, summary in results["per_object"].items()
            if summary[evaluator.NUM_INSTANCES_KEY]]
    average = dict(results["average"], AP=results["average"][evaluator.MEAN_AP_KEY])
    for name, summary in rows + [("Average", average)]:
        lines.append(
            f"{name:<18} {_percent(summary[evaluator.MIXED_ADD_KEY]):>7} {_percent(summary[evaluator.ADD_KEY]):>7} "
            f"{_percent(summary[evaluator.ADDS_KEY]):>7} {_percent(summary[evaluator.PROJ2D_KEY]):>7} "
            f"{_percent(summary[evaluator.CM_DEGREE_KEY]):>7} {_percent(summary[evaluator.AP_KEY]):>7} "
            f"{_mean_std(summary[evaluator.TRANSLATION_MEAN_KEY], summary[evaluator.TRANSLATION_STD_KEY]):>15} "
            f"{_mean_std(summary[evaluator.ROTATION_MEAN_KEY], summary[evaluator.ROTATION_STD_KEY]):>15} "
            f"{_mean_std(summary[evaluator.MIXED_DISTANCE_MEAN_KEY], summary[evaluator.MIXED_DISTANCE_STD_KEY]):>17} "
            f"{summary[evaluator.NUM_DETECTED_KEY]:>4}/{summary[evaluator.NUM_INSTANCES_KEY]:<4}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- files


def _finite(value):
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def results_to_json(results, objects, settings):
    """Every number of an evaluation as JSON-ready data (NaN and inf as null)."""
    per_object = {}
    for label, summary in results["per_object"].items():
        info = objects[label]
        distances = results["distances"][label]
        per_object[info.name] = {
            "label": int(label),
            "object_id": info.object_id,
            "symmetric": bool(info.symmetric),
            "diameter": float(info.diameter),
            "metrics": {key: _finite(value) for key, value in summary.items()},
            "per_instance_distances": {key: [_finite(float(v)) for v in distances[key]] for key in ("add", "adds")},
        }
    return {
        "settings": settings,
        "average": {key: _finite(value) for key, value in results["average"].items()},
        "per_object": per_object,
    }


def save_plot(results, objects, path, thresholds=PLOT_THRESHOLDS):
    """ADD(-S) accuracy against the threshold (fraction of the diameter), one curve per object."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4.5))
    curves = []
    for label, distances in results["distances"].items():
        if len(distances["mixed"]) == 0:
            continue
        curve = evaluator.accuracy_curve(distances["mixed"], distances["diameter"], thresholds)
        curves.append(curve)
        axes.plot(thresholds, 100.0 * curve, label=_object_label(objects[label]))
    if curves:
        axes.plot(thresholds, 100.0 * np.mean(curves, axis=0), "k--", label="Average")
    axes.axvline(0.1, color="grey", linewidth=0.8)
    axes.set_xlabel("threshold (fraction of the object diameter)")
    axes.set_ylabel("ADD(-S) accuracy [%]")
    axes.set_ylim(0, 100)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
