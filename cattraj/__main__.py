"""``python -m cattraj`` runs the CLI."""

from cattraj.cli import main

main()
