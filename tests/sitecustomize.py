"""Subprocesses of the tests with ``FAKE_CUDA`` set get the CUDA stand-in of ``fakecuda.py``."""
import os

if os.environ.get("FAKE_CUDA"):
    import fakecuda

    fakecuda.install(os.environ["FAKE_CUDA"])
