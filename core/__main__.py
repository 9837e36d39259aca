"""``python -m nerfhub`` is the ``nerfhub`` console script."""

from nerfhub.cli import main

raise SystemExit(main())
