"""The zoo of base and edited checkpoints."""

from .store import ZooEntry, ZooError, ZooIntegrityError, ZooStore, parse_ref

__all__ = ["ZooEntry", "ZooError", "ZooIntegrityError", "ZooStore", "parse_ref"]
