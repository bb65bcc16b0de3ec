"""``python -m pipeline`` runs the command-line front end."""

from pipeline.cli import main

raise SystemExit(main())
