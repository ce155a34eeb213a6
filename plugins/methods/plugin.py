"""Registers the built-in edit methods (entry point ``more_framework``)."""

from more_framework import hookimpl

from .more_method import MoREMethod


@hookimpl
def more_register_methods():
    return [MoREMethod]
