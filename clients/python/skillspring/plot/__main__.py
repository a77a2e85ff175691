"""``python -m skillspring.plot`` (see ``--help``)."""

from .cli import main

raise SystemExit(main())
