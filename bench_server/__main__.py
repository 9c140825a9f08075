"""``python -m bench_server`` runs the command-line interface."""

from bench_server.cli import main

raise SystemExit(main())
