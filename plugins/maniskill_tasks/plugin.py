"""Registers the ManiSkill3 tasks (entry point ``more_framework``). Importing this module does not import
ManiSkill: environments are built on first use."""

from more_framework import hookimpl

from .task import PushPillarsTask, PushWallTask


@hookimpl
def more_register_tasks():
    return [PushWallTask, PushPillarsTask]
