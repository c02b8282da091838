"""``RVAFPolicy``: the trained model behind the project's ``Policy`` interface.

``predict(observation, instruction)`` fuses the cameras into a cloud, runs both stages and
turns the prediction into a ``KeyframeAction`` in the robot base frame.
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
    ) -> RVAFPolicy:
        """``encoder_weights``: RVAF++ only, where SAM2's base weights are now, in place of the
        location the checkpoint remembers (``config.sam2.weights``)."""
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
        prediction = self.model.predict(self.batch_for(observation, instruction))
        self.last_prediction = prediction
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
