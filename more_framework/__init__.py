"""more: behaviour uncloning of robot policies with MoRE (Mode Redirection)."""

from .plugin_api.hookspecs import hookimpl

__version__ = "0.1.0"
__all__ = ["hookimpl", "__version__"]
