"""An evaluation episode's stored predictions in rerun: per keyframe step, each stage's heatmap
over each virtual view, on the RGB of that view.

``rvaf eval --save-predictions`` stores them (``rvaf_core.prediction_records``); without it an
evaluation directory has none and the episode's text says so. Entity paths, at the episode's
time on the timeline ``episode`` and the step's on ``step``:

    evaluation/views/stage{s}/view{v}/rgb       the virtual view's RGB, as the stage saw it
    evaluation/views/stage{s}/view{v}/heatmap   the heatmap's probabilities scaled to its peak,
                                                black → red → yellow → white, half opaque
                                                over the RGB
    evaluation/views/stage{s}/view{v}/peak      the heatmap's most probable pixel
    evaluation/attention/stage{s}/view{v}/rgb   the same view again, under …
    evaluation/attention/stage{s}/view{v}/mass  … the attention mass its image tokens got in
                                                the stage's last inter-view block (each token
                                                a patch of the view), on the same ramp

Axes: v views, S view size in pixels.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import rerun as rr

from rvaf_core.prediction_records import (
    EpisodePredictions,
    PredictionIndex,
    index_predictions,
    predictions_path,
    read_predictions,
)

PEAK_COLOUR = (0, 255, 255)
HEATMAP_OPACITY = 0.5
_HEATMAP_KEY = re.compile(r"^stage(\d+)/heatmaps$")
# the ramp's stops: 0 black, 1/3 red, 2/3 yellow, 1 white
_RAMP = np.array([[0, 0, 0], [255, 0, 0], [255, 255, 0], [255, 255, 255]], np.float64)


def episode_predictions(evaluation_dir: Path, task: str, seed: int) -> PredictionIndex | None:
    """The checked header of the episode's predictions file, None where there is none;
    ``PredictionFileError`` for a damaged one (so ``rvaf view`` refuses before writing)."""
    path = predictions_path(evaluation_dir, task, seed)
    return index_predictions(path) if path.is_file() else None


def heatmap_colours(heatmap: np.ndarray) -> np.ndarray:
    """(S, S) probabilities → (S, S, 3) uint8, scaled to the heatmap's own peak (a flat
    heatmap of 1/S² would otherwise be black everywhere)."""
    values = heatmap.astype(np.float64)
    peak = max(float(values.max()), float(np.finfo(np.float64).tiny))
    scaled = values / peak  # (S, S) in [0, 1]
    stops = np.linspace(0.0, 1.0, len(_RAMP))
    channels = [np.interp(scaled, stops, _RAMP[:, c]) for c in range(3)]
    return np.stack(channels, axis=-1).round().astype(np.uint8)  # (S, S, 3)


def log_predictions(stream: rr.RecordingStream, index: PredictionIndex) -> int:
    """Log every step of the predictions behind ``index`` at the stream's current episode
    time; returns the number of heatmap images logged."""
    predictions: EpisodePredictions = read_predictions(index.path)
    images = 0
    for k, step in enumerate(predictions.steps):
        stream.set_time("step", sequence=k)
        for key in sorted(step):
            match = _HEATMAP_KEY.match(key)
            if match is None:
                continue
            stage = match.group(1)
            heatmaps = step[key]  # (v, S, S)
            rgb = step.get(f"stage{stage}/views_rgb")  # (v, S, S, 3) or None
            for v, heatmap in enumerate(heatmaps):
                base = f"evaluation/views/stage{stage}/view{v}"
                if rgb is not None:
                    stream.log(f"{base}/rgb", rr.Image(rgb[v], draw_order=0.0))
                stream.log(
                    f"{base}/heatmap",
                    rr.Image(heatmap_colours(heatmap), opacity=HEATMAP_OPACITY, draw_order=1.0),
                )
                row, column = np.unravel_index(int(np.argmax(heatmap)), heatmap.shape)
                stream.log(
                    f"{base}/peak",
                    rr.Points2D(
                        [[column + 0.5, row + 0.5]], colors=[PEAK_COLOUR], radii=1.5, draw_order=2.0
                    ),
                )
                images += 1
            attention = step.get(f"stage{stage}/attention")  # (v, h, w) or None
            if attention is not None:
                _log_attention(stream, stage, attention, rgb, heatmaps.shape[-1])
    stream.disable_timeline("step")  # the episode's other entities have no step
    return images


def _log_attention(
    stream: rr.RecordingStream,
    stage: str,
    attention: np.ndarray,
    rgb: np.ndarray | None,
    size: int,
) -> None:
    """Each view's token attention (h, w), every token drawn as its patch of the S × S view."""
    patch = size // attention.shape[-1]
    for v, mass in enumerate(attention):
        base = f"evaluation/attention/stage{stage}/view{v}"
        if rgb is not None:
            stream.log(f"{base}/rgb", rr.Image(rgb[v], draw_order=0.0))
        pixels = np.kron(mass.astype(np.float64), np.ones((patch, patch)))  # (S, S)
        stream.log(
            f"{base}/mass",
            rr.Image(heatmap_colours(pixels), opacity=HEATMAP_OPACITY, draw_order=1.0),
        )
