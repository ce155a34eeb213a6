"""Built-in plugins of more (installed as ``more_plugins``); each registers through the ``more_framework`` entry-point group."""
