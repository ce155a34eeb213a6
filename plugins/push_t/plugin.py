"""Registers the ``push_t`` task (entry point ``more_framework``)."""

from more_framework import hookimpl

from .task import PushTTask


@hookimpl
def more_register_tasks():
    return [PushTTask]
