"""``python -m pgg``: the same command line as the ``pgg`` script."""

from pgg.cli import main

raise SystemExit(main())
