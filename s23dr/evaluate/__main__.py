"""``python -m s23dr.evaluate`` (``cli.main``)."""
import sys

from .cli import main

sys.exit(main())
