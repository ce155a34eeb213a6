"""Registers the ``quadruped`` task (entry point ``more_framework``)."""

from more_framework import hookimpl

from .task import QuadrupedTask


@hookimpl
def more_register_tasks():
    return [QuadrupedTask]
