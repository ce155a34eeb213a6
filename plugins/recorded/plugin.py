"""Registers the data-only ``recorded`` task (entry point ``more_framework``)."""

from more_framework import hookimpl

from .task import RecordedTask


@hookimpl
def more_register_tasks():
    return [RecordedTask]
