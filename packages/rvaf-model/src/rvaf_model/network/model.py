"""The RVAF network: coarse-to-fine stages over virtual views, and the action heads.

Stage 1 sees the whole scene; with ``coarse_to_fine`` stage 2 re-renders the cloud around
stage 1's point (in training: the ground truth plus noise, as RVT-2) zoomed by ``zoom`` and
refines the translation; rotation, gripper and collision come from the last stage (and stage
1 too with ``head_sees_stage1``).

RVAF++ (``config.sam2`` set, paper §III-F): one SAM2 image encoder with LoRA
(``Sam2ImageEncoder``) encodes the RGB of every stage's views; each stage fuses the features
into its tokens and its heatmap upsampling. The encoder's base weights come from
``config.sam2.weights`` on disk, or from ``image_encoder`` when one is passed in.

Axes: b batch, v views, c channels, S view size, g grid points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

import ampattention
from rvaf_model.config import RVAFConfig
from rvaf_model.encoders.sam2_encoder import Sam2Features, Sam2ImageEncoder
from rvaf_model.geometry.renderer import RGB, VirtualViewRenderer
from rvaf_model.network.action_head import ActionHead, ActionLogits
from rvaf_model.network.batch import Batch
from rvaf_model.network.heatmap_point import cube_grid, heatmap_scores, refine_on_lattice
from rvaf_model.network.losses import rotation_loss, translation_loss
from rvaf_model.network.stage_network import StageNetwork
from rvaf_model.network.targets import gaussian_heatmaps


@dataclass
class Prediction:
    position: torch.Tensor  # (b, 3) cube coordinates
    rotation_bins: torch.Tensor  # (b, 3)
    gripper_open: torch.Tensor  # (b,) bool
    ignore_collisions: torch.Tensor  # (b,) bool
    heatmaps: list[torch.Tensor]  # per stage, (b, v, S, S) probabilities
    stage_points: list[torch.Tensor]  # per stage, (b, 3) cube coordinates


class RVAFModel(nn.Module):
    def __init__(
        self, config: RVAFConfig, text_dim: int, image_encoder: Sam2ImageEncoder | None = None
    ) -> None:
        super().__init__()
        self.config = config
        if image_encoder is not None and config.sam2 is None:
            raise ValueError("an image_encoder was given but config.sam2 is None (not RVAF++)")
        if config.sam2 is not None and image_encoder is None:
            image_encoder = Sam2ImageEncoder.load(config.sam2, config.encoder_image_size)
        self.image_encoder = image_encoder  # None for RVAF: nothing registered
        visual_dim = image_encoder.feature_dim if image_encoder is not None else None
        self.renderer = VirtualViewRenderer(config.image_size, config.views)
        self.stages = nn.ModuleList([StageNetwork(config, text_dim, visual_dim)])
        if config.coarse_to_fine:
            self.stages.append(StageNetwork(config, text_dim, visual_dim))
        self.instruction_summary = nn.Linear(text_dim, config.width)
        self.action_head = ActionHead(
            config.width,
            len(config.views),
            config.rotation_bins,
            stages=2 if config.head_sees_stage1 else 1,
        )
        self.register_buffer("grid", cube_grid(config.grid_resolution), persistent=False)
        # The grid's pixels in a stage's views: in each stage's own frame the grid is the
        # same, so its projection is a constant (1, v, g, 2), computed once.
        grid_pixels = self.renderer.project(self.grid[None])
        self.register_buffer("grid_pixels", grid_pixels, persistent=False)

    # ------------------------------------------------------------------ rendering

    def _render(self, batch: Batch, center: torch.Tensor | None) -> torch.Tensor:
        zoom = self.config.zoom if center is not None else 1.0
        return self.renderer.render(
            batch.points, batch.colours, batch.valid, center=center, zoom=zoom
        )

    def _visual(self, images: torch.Tensor) -> Sam2Features | None:
        """RVAF++: SAM2 features of the rendered views' RGB; None for RVAF."""
        if self.image_encoder is None:
            return None
        rgb = rearrange(images[:, :, RGB], "b v c H W -> (b v) c H W")  # (b·v, 3, S, S)
        return self.image_encoder(rgb)

    def _run_stage(self, stage: StageNetwork, batch: Batch, center: torch.Tensor | None):
        images = self._render(batch, center)  # (b, v, 10, S, S)
        return stage(
            images, batch.text, batch.text_mask, batch.proprio, visual=self._visual(images)
        )

    def _project(self, points: torch.Tensor, center: torch.Tensor | None) -> torch.Tensor:
        """(b, p, 3) cube points → (b, v, p, 2) pixels in the stage's views."""
        zoom = self.config.zoom if center is not None else 1.0
        return self.renderer.project(points, center=center, zoom=zoom)

    def _instruction(self, batch: Batch) -> torch.Tensor:
        """(b, d): the masked mean of the instruction's token embeddings, projected."""
        weights = batch.text_mask.to(batch.text.dtype)[..., None]  # (b, t, 1)
        mean = (batch.text * weights).sum(1) / weights.sum(1).clamp_min(1.0)
        return self.instruction_summary(mean)

    # ------------------------------------------------------------------ training

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss of eq. 10 and its parts, for a batch with targets."""
        if not batch.has_targets():
            raise ValueError("forward() needs a batch with targets; use predict() for inference")
        config = self.config
        target = batch.target_position  # (b, 3)
        losses: dict[str, torch.Tensor] = {}
        center = None
        features, pixels = [], []  # per stage
        for index, stage in enumerate(self.stages):
            if index == 1:
                noise = (torch.rand_like(target) * 2 - 1) * config.stage2_location_noise
                center = target + noise
            heatmaps, stage_features = self._run_stage(stage, batch, center)
            stage_pixels = self._project(target[:, None], center)[:, :, 0]  # (b, v, 2)
            goal = gaussian_heatmaps(stage_pixels, config.image_size, config.heatmap_sigma)
            losses[f"translation_{index + 1}"] = translation_loss(heatmaps, goal)
            features.append(stage_features)
            pixels.append(stage_pixels)
        condition = self._jittered(batch.rotation_bins)
        logits = self.action_head(
            *self._head_inputs(features, pixels),
            self._instruction(batch),
            config.image_size,
            condition,
        )
        losses["rotation"] = rotation_loss(logits.rotation, batch.rotation_bins)
        losses["gripper"] = F.cross_entropy(logits.gripper.float(), batch.gripper_open)
        losses["collision"] = F.cross_entropy(logits.collision.float(), batch.ignore_collisions)
        weights = {"rotation": config.rotation_weight}
        task_loss = sum(weights.get(name, 1.0) * value for name, value in losses.items())
        cmrr = ampattention.cmrr_loss(self)
        loss = task_loss + config.cmrr_weight * cmrr
        metrics = {name: float(value.detach()) for name, value in losses.items()}
        metrics["cmrr"] = float(cmrr.detach())
        metrics["loss"] = float(loss.detach())
        return loss, metrics

    def _head_inputs(
        self, features: list[torch.Tensor], pixels: list[torch.Tensor]
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Of the stages run (features and the target's pixels, in order), those the action
        head reads: the last, after stage 1 with ``head_sees_stage1``."""
        if self.config.head_sees_stage1:
            return [features[0], features[-1]], [pixels[0], pixels[-1]]
        return [features[-1]], [pixels[-1]]

    def _jittered(self, bins: torch.Tensor) -> torch.Tensor:
        """Teacher-forcing bins with ±jitter (RVT-2), so the later axes learn to tolerate the
        earlier axes' small mistakes."""
        jitter = self.config.rotation_jitter_bins
        if not self.training or jitter == 0:
            return bins
        offsets = torch.randint(-jitter, jitter + 1, bins.shape, device=bins.device)
        return (bins + offsets) % self.config.rotation_bins

    # ------------------------------------------------------------------ inference

    @torch.inference_mode()
    def predict(self, batch: Batch) -> Prediction:
        config = self.config
        b = batch.size
        center = None
        heatmaps_out, points_out = [], []
        features, pixels = [], []  # per pass
        point = None
        # With coarse_to_fine, stage 2 may run again around its own answer (stage2_passes).
        schedule = list(self.stages) + [self.stages[-1]] * (
            config.stage2_passes - 1 if config.coarse_to_fine else 0
        )
        for index, stage in enumerate(schedule):
            if index >= 1:
                center = point
            heatmaps, stage_features = self._run_stage(stage, batch, center)
            grid = self.grid.to(heatmaps.device)[None].expand(b, -1, -1)  # in this stage's frame
            grid_pixels = self.grid_pixels.to(heatmaps.device).expand(b, -1, -1, -1)
            scores = heatmap_scores(heatmaps, grid_pixels, config.image_size)
            local = grid[torch.arange(b), scores.argmax(dim=1)]  # (b, 3)
            if config.grid_refinement > 1:
                local = refine_on_lattice(
                    heatmaps,
                    local,
                    self.renderer.project,  # the stage's own frame, as for the grid
                    config.image_size,
                    cell=2.0 / config.grid_resolution,
                    subdivisions=config.grid_refinement,
                )
            point = local if center is None else center + local / config.zoom
            features.append(stage_features)
            pixels.append(self._project(point[:, None], center)[:, :, 0])
            heatmaps_out.append(torch.softmax(heatmaps.flatten(2), -1).view_as(heatmaps))
            points_out.append(point)
        logits: ActionLogits = self.action_head(
            *self._head_inputs(features, pixels), self._instruction(batch), config.image_size
        )
        bins = torch.stack(
            [
                logits.rotation[:, 0].argmax(-1),
                logits.rotation[:, 1].argmax(-1),
                logits.rotation[:, 2].argmax(-1),
            ],
            dim=1,
        )
        return Prediction(
            position=point,
            rotation_bins=bins,
            gripper_open=logits.gripper.argmax(-1) == 1,
            ignore_collisions=logits.collision.argmax(-1) == 1,
            heatmaps=heatmaps_out,
            stage_points=points_out,
        )
