"""``python -m clue_ai`` runs the command line."""

from clue_ai.cli import main

main()
