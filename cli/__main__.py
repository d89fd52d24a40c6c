"""Allows ``python -m shapesense``."""

from shapesense.main import main

raise SystemExit(main())
