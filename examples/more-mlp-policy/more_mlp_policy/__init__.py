"""A worked example of a third-party more plugin package (see docs/plugins.md)."""
