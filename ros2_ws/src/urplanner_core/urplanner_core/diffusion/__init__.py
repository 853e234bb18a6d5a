"""Expert data diffusion (ED2, Sec. V): demonstrations, a DDPM over joint trajectories with a
temporal U-Net, verified samples as (s, a, r, s′) in the expert memory."""

from urplanner_core.diffusion.ddpm import (
    ED2Config,
    GaussianDiffusion,
    build_model,
    load_ed2,
    save_ed2,
    train_ed2,
)
from urplanner_core.diffusion.demos import Demonstrations, make_demonstrations, resample
from urplanner_core.diffusion.expert import (
    ExpertStats,
    Transitions,
    fill_expert_memory,
    trajectories_to_transitions,
)
from urplanner_core.diffusion.schedule import DiffusionSchedule
from urplanner_core.diffusion.temporal_unet import TemporalUnet

__all__ = [
    "Demonstrations",
    "DiffusionSchedule",
    "ED2Config",
    "ExpertStats",
    "GaussianDiffusion",
    "TemporalUnet",
    "Transitions",
    "build_model",
    "fill_expert_memory",
    "load_ed2",
    "make_demonstrations",
    "resample",
    "save_ed2",
    "train_ed2",
    "trajectories_to_transitions",
]
