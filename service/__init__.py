"""The floclab web service."""

from floclab.engine import __version__

__all__ = ["__version__"]
