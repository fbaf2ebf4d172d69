"""``python -m s23dr.research.vote``: see ``train.py``."""
from .train import main

main()
