"""Registers the ``knife_handover`` task (entry point ``more_framework``)."""

from more_framework import hookimpl

from .task import KnifeHandoverTask


@hookimpl
def more_register_tasks():
    return [KnifeHandoverTask]
