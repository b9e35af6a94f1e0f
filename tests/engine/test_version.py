"""The version is defined once (engine/__init__.py); the installed metadata reads it."""

import importlib.metadata

import floclab.engine


def test_installed_version_is_the_engines():
    assert importlib.metadata.version("floclab") == floclab.engine.__version__
