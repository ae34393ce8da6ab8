"""The toolkit's version: the one source that pyproject.toml, the packages and every saved
result read."""

__version__ = "0.1.0"

__all__ = ["__version__", "toolkit_version"]


def toolkit_version() -> str:
    """The toolkit's version string (``powdershear.__version__``)."""
    return __version__
