"""``python -m metis_eval`` runs the CLI."""

from metis_eval.cli import main

main()
