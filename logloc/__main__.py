"""Entry point for ``python -m logloc``."""

from logloc.cli import main

raise SystemExit(main())
