"""Registers the LeRobot Diffusion Policy backbone (entry point ``more_framework``). Its policies work with the
``dp_action_reconstruction`` features of the diffusion_policy plugin."""

from more_framework import hookimpl

from .backbone import LeRobotDiffusionBackbone


@hookimpl
def more_register_backbones():
    return [LeRobotDiffusionBackbone]
