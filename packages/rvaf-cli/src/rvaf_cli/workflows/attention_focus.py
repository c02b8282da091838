"""Where the trained model's attention goes, in simulation: the share of attention on the
task-relevant regions (TRR: the pixels of the bodies the instruction is about, from the
simulator's segmentation) and on task-irrelevant regions (TIR), as in the paper's Fig. 1c.

Measured on the first observation of unseen episodes, from the last inter-view block of stage
1 (the whole scene); attention maps of differential heads are taken in absolute value.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch


@dataclass(frozen=True)
class AttentionFocus:
    trr: float  # mean share of attention on task-relevant regions
    tir: float  # mean share on task-irrelevant (non-empty) regions
    ratio: float  # mean of TRR / TIR per episode
    episodes: int


def attention_focus(
    policy, tasks: tuple[str, ...], seeds: list[int], figure_dir: Path | None = None
) -> AttentionFocus:
    from rvaf_model.analysis.attention import (
        capture_attention,
        occupied_pixels,
        relevance_masks,
        save_attention_figure,
        trr_tir,
    )
    from rvaf_model.geometry.point_cloud import (
        fuse_observation,
        fuse_segmentation,
        pad_point_clouds,
    )
    from rvaf_model.network.batch import Batch
    from rvaf_model.training.data import proprioception
    from rvaf_sim.simulation import Simulation

    model, config = policy.model, policy.config
    trrs, tirs, ratios = [], [], []
    for task in tasks:
        for seed in seeds:
            with Simulation(task, seed) as sim:
                observation = sim.observe()
                relevant_ids = {sim.body_id(name) for name in sim.task.relevant_bodies()}
                instruction = sim.instruction()
            points, colours = fuse_observation(observation, config.scene_bounds)
            ids = fuse_segmentation(observation, config.scene_bounds)
            keep = np.random.default_rng(seed).permutation(len(points))[: config.max_points]
            points, colours, ids = points[keep], colours[keep], ids[keep]
            cloud, rgb, valid = pad_point_clouds([(points, colours)])
            text, text_mask = policy.text_encoder.encode([instruction])
            proprio = torch.as_tensor(proprioception(observation, 0))[None]
            batch = Batch(cloud, rgb, valid, text, text_mask, proprio).to(policy.device)
            with capture_attention(model) as capture:
                prediction = model.predict(batch)
            block = capture.stages()[0][-1]  # stage 1, last (inter-view) block
            mass = block.token_attention()  # (1, v, h, w)
            relevant = torch.as_tensor(np.isin(ids, list(relevant_ids)))[None]
            relevance = relevance_masks(
                batch.points, relevant.to(batch.points.device), model.renderer, valid=batch.valid
            )
            images = model.renderer.render(batch.points, batch.colours, batch.valid)
            trr, tir, ratio = trr_tir(
                mass, relevance, config.patch_size, occupied=occupied_pixels(images)
            )
            trrs.append(float(trr[0]))
            tirs.append(float(tir[0]))
            ratios.append(float(ratio[0]))
            if figure_dir is not None:
                save_attention_figure(
                    figure_dir / f"{task}_{seed}.png",
                    images[0],
                    prediction.heatmaps[0][0],
                    mass[0],
                    f"{task}: {instruction} (TRR {trr[0]:.2f}, TIR {tir[0]:.2f})",
                    view_names=config.views,
                )
    return AttentionFocus(
        float(np.mean(trrs)), float(np.mean(tirs)), float(np.mean(ratios)), len(trrs)
    )
