"""``python -m s23dr.viz``: see ``cli.py``."""
from .cli import main

main()
