"""``python -m s23dr.pointnet.vote``: see ``train.py``."""
from .train import main

main()
