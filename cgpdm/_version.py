"""The library version (the bottom of the stack: model files record it)."""

__version__ = "0.1.0"
