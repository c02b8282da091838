"""``RVAFPolicy``: the trained model behind the project's ``Policy`` interface.

``predict(observation, instruction)`` fuses the cameras into a cloud, runs both stages and
turns the prediction into a ``KeyframeAction`` in the robot base frame. ``diagnostics()``
(``rvaf_core.policy.DiagnosticPolicy``, asked by ``rvaf eval --save-predictions``) hands over
what that step saw and predicted: each stage's heatmaps, virtual views and point.

Axes: v views, S view size in pixels.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from rvaf_core.types import KeyframeAction, Observation
from rvaf_model.checkpoint.directory import load_config, load_weights, verify_checkpoint
from rvaf_model.checkpoint.files import CheckpointError
from rvaf_model.checkpoint.training_state import training_cameras
from rvaf_model.config import RVAFConfig
from rvaf_model.encoders.text_encoder import TextEncoder, make_text_encoder
from rvaf_model.geometry.point_cloud import cube_to_base, pad_point_clouds
from rvaf_model.geometry.renderer import RGB
from rvaf_model.network.batch import Batch
from rvaf_model.network.model import Prediction, RVAFModel
from rvaf_model.network.targets import bins_to_quaternion
from rvaf_model.training.data import observation_cloud, proprioception


class RVAFPolicy:
    def __init__(
        self,
        model: RVAFModel,
        text_encoder: TextEncoder,
        *,
        device: torch.device | str = "cpu",
        seed: int = 0,
        cameras: tuple[str, ...] | None = None,
    ) -> None:
        """``cameras``: the cameras the model was trained on (used alone at test time); None =
        whatever cameras an observation has."""
        self.model = model.to(device).eval()
        self.cameras = cameras
        self.config: RVAFConfig = model.config
        self.text_encoder = text_encoder
        self.device = torch.device(device)
        self._seed = seed
        self.reset()

    @classmethod
    def from_checkpoint(
        cls,
        directory: Path | str,
        device: str = "cpu",
        encoder_weights: Path | str | None = None,
        grid_refinement: int | None = None,
        stage2_passes: int | None = None,
    ) -> RVAFPolicy:
        """``encoder_weights``: RVAF++ only, where SAM2's base weights are now, in place of the
        location the checkpoint remembers (``config.sam2.weights``). ``grid_refinement`` and
        ``stage2_passes``: the decoding's settings (``RVAFConfig``) in place of the
        checkpoint's; they change no weight."""
        # Everything about the checkpoint's files is checked before the text encoder and the
        # model are built (seconds, and progress output), so a damaged one is refused at once.
        config = load_config(Path(directory))
        cameras = training_cameras(Path(directory))
        verify_checkpoint(Path(directory))
        if encoder_weights is not None:
            if config.sam2 is None:
                raise CheckpointError(f"{directory} is not RVAF++: it has no SAM2 encoder to load")
            sam2 = dataclasses.replace(config.sam2, weights=str(encoder_weights))
            config = dataclasses.replace(config, sam2=sam2)
        decoding = {"grid_refinement": grid_refinement, "stage2_passes": stage2_passes}
        chosen = {name: value for name, value in decoding.items() if value is not None}
        if chosen:
            config = dataclasses.replace(config, **chosen)
        encoder = make_text_encoder(
            config.text_encoder,
            clip_weights=config.clip_weights,
            max_tokens=config.text_tokens,
            device=device,
        )
        model = RVAFModel(config, encoder.dim)
        load_weights(Path(directory), model)
        return cls(model, encoder, device=device, cameras=cameras)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss and its parts for a batch with targets (``RVAFModel.forward``)."""
        return self.model(batch.to(self.device))

    def reset(self) -> None:
        self.step = 0
        self._rng = np.random.default_rng(self._seed)
        self.last_prediction: Prediction | None = None
        self._last_batch: Batch | None = None  # the latest predict's input, for diagnostics()

    def _select_cameras(self, observation: Observation) -> Observation:
        if self.cameras is None:
            return observation
        missing = [name for name in self.cameras if name not in observation.cameras]
        if missing:
            raise ValueError(
                f"the checkpoint was trained on cameras {list(self.cameras)}; the observation "
                f"has {sorted(observation.cameras)} (missing {missing})"
            )
        if set(observation.cameras) == set(self.cameras):
            return observation
        return dataclasses.replace(
            observation, cameras={name: observation.cameras[name] for name in self.cameras}
        )

    def batch_for(self, observation: Observation, instruction: str) -> Batch:
        observation = self._select_cameras(observation)
        points, colours = observation_cloud(observation, self.config, self._rng)
        cloud_points, cloud_colours, valid = pad_point_clouds([(points, colours)])
        text, text_mask = self.text_encoder.encode([instruction])
        proprio = torch.as_tensor(proprioception(observation, self.step))[None]
        return Batch(cloud_points, cloud_colours, valid, text, text_mask, proprio).to(self.device)

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        batch = self.batch_for(observation, instruction)
        prediction = self.model.predict(batch)
        self.last_prediction, self._last_batch = prediction, batch
        self.step += 1
        position = cube_to_base(
            prediction.position[0].cpu().numpy()[None].astype(np.float64), self.config.scene_bounds
        )[0]
        quaternion = bins_to_quaternion(
            prediction.rotation_bins[0].cpu().numpy(), self.config.rotation_bins
        )
        return KeyframeAction(
            position,
            quaternion,
            gripper_open=bool(prediction.gripper_open[0]),
            ignore_collisions=bool(prediction.ignore_collisions[0]),
        )

    @property
    def last_batch(self) -> Batch | None:
        """The latest ``predict``'s model input (None before the first), for diagnostics that
        run the model again on it (``rvaf_cli.workflows.attention_diagnostics``)."""
        return self._last_batch

    def diagnostics(self) -> dict[str, np.ndarray]:
        """The latest ``predict``, per stage s (0-based): ``stage{s}/heatmaps`` (v, S, S)
        float16 probabilities (summing to 1 per view), ``stage{s}/views_rgb`` (v, S, S, 3)
        uint8, the RGB of the virtual views the stage saw, and ``stage{s}/point`` (3,) float32,
        its predicted point in cube coordinates.

        The views are rendered again from the kept cloud (the renderer is deterministic, so
        they are the images the stage saw), so that ``predict`` keeps nothing it does not
        need; the cost, one rendering per stage, is paid only when this is called. Attention
        maps are not included: capturing them (``rvaf_model.analysis.attention``) runs every
        attention layer a second time. ``RuntimeError`` before the first ``predict``."""
        prediction, batch = self.last_prediction, self._last_batch
        if prediction is None or batch is None:
            raise RuntimeError("diagnostics() needs a predict() first")
        result: dict[str, np.ndarray] = {}
        for s, (heatmaps, point) in enumerate(
            zip(prediction.heatmaps, prediction.stage_points, strict=True)
        ):
            # stage 1 (s = 0) sees the whole cube; stage 2 the cube around stage 1's point
            center = None if s == 0 else prediction.stage_points[s - 1]
            zoom = 1.0 if center is None else self.config.zoom
            images = self.model.renderer.render(
                batch.points, batch.colours, batch.valid, center=center, zoom=zoom
            )  # (1, v, 10, S, S)
            rgb = images[0, :, RGB].permute(0, 2, 3, 1)  # (v, S, S, 3) in [0, 1]
            result[f"stage{s}/heatmaps"] = heatmaps[0].float().cpu().numpy().astype(np.float16)
            result[f"stage{s}/views_rgb"] = (
                (rgb.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).cpu().numpy()
            )
            result[f"stage{s}/point"] = point[0].float().cpu().numpy()
        return result
