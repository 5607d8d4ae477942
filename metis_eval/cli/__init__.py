"""The ``metis-eval`` command line."""

from metis_eval.cli.main import app, main

__all__ = ["app", "main"]
