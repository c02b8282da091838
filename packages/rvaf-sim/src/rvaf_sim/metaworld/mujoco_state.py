"""The MuJoCo state of one Meta-World step, kept so that the step can be rendered later.

A demonstration runs densely (every environment step) but renders only the frames that the
dataset stores; the rest of the stream is kept as these states. What a frame shows is a
function of ``qpos`` and of the mocap body that drives the hand (a mocap body has no qpos:
its pose lives in ``mocap_pos``/``mocap_quat``); ``mj_forward`` recomputes everything that the
renderer and Meta-World's ``tcp_center`` read from them. ``qvel``, ``ctrl`` and the solver's
warm start are kept as well, so that a restored state also continues like the original (the
next ``mj_step`` sees the same inputs), and ``time`` so that the frame keeps its timestamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class MuJoCoState:
    """Copies of the ``MjData`` fields that define one instant (see the module docstring)."""

    time: float  # simulated seconds, MuJoCo's clock (not reset to 0 by Meta-World's reset)
    qpos: np.ndarray  # (nq,) generalised positions
    qvel: np.ndarray  # (nv,) generalised velocities
    mocap_pos: np.ndarray  # (nmocap, 3) metres, the hand's mocap target
    mocap_quat: np.ndarray  # (nmocap, 4) w, x, y, z (MuJoCo's order), as Meta-World holds it
    ctrl: np.ndarray  # (nu,) the finger actuators' command
    qacc_warmstart: np.ndarray  # (nv,) the constraint solver's warm start

    @classmethod
    def capture(cls, data: mujoco.MjData) -> MuJoCoState:
        return cls(
            time=float(data.time),
            qpos=data.qpos.copy(),
            qvel=data.qvel.copy(),
            mocap_pos=data.mocap_pos.copy(),
            mocap_quat=data.mocap_quat.copy(),
            ctrl=data.ctrl.copy(),
            qacc_warmstart=data.qacc_warmstart.copy(),
        )

    def restore(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Put ``data`` back into this state and recompute what depends on it (``mj_forward``).

        ``ValueError`` if the state was captured from a model of other dimensions."""
        expected = {
            "qpos": (model.nq,),
            "qvel": (model.nv,),
            "mocap_pos": (model.nmocap, 3),
            "mocap_quat": (model.nmocap, 4),
            "ctrl": (model.nu,),
            "qacc_warmstart": (model.nv,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"state field {name} has shape {got}, the model needs {shape}")
        data.time = self.time
        data.qpos[:] = self.qpos
        data.qvel[:] = self.qvel
        data.mocap_pos[:] = self.mocap_pos
        data.mocap_quat[:] = self.mocap_quat
        data.ctrl[:] = self.ctrl
        data.qacc_warmstart[:] = self.qacc_warmstart
        mujoco.mj_forward(model, data)
