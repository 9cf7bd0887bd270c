"""The JSON schemas of the recorded channels: Foxglove's (foxglove.py) and the
project's own, one module each. Every module exposes ``NAME`` and ``SCHEMA``."""
