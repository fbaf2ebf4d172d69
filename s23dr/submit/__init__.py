"""From a trained entry to a leaderboard score: a lean submission repo, a rehearsal of the
harness that runs it, and the push.

    python -m s23dr.submit build --out DIR [--weights W] [--wheels] [--python-version 3.10]
    python -m s23dr.submit check DIR --data SRC [--bare] [--python PY] [--variant 2025|2026] [--time-limit S]
    python -m s23dr.submit push DIR --repo OWNER/NAME [--private]

One module a concern:

- ``build``    the lean model repo: ``script.py``, the code the entry imports, the weights, a
               ``requirements.txt`` of the runtime's packages, the model card;
- ``wheels``   ``packages/``: the wheels of every runtime dependency but torch, for the target
               interpreter and platform (``pip download --only-binary``);
- ``sandbox``  what the harness does to the process: ``connect()`` refused (its ``LD_PRELOAD``
               shim, ``socket_kit.c``, or a Python-level guard), a fresh ``HOME``, a kill at the
               time limit;
- ``bare``     a bare interpreter like the leaderboard image's (torch, numpy, pandas, pyarrow,
               pillow, huggingface_hub and nothing else), fresh for every rehearsal;
- ``check``    the rehearsal: DIR as ``output_path``, SRC laid out as ``/tmp/data``, the report;
- ``push``     ``huggingface_hub`` ``create_repo`` + ``upload_folder`` (weights and wheels as LFS).

How the harness runs an entry is in ``docs/hoho_format.md`` §4 and ``docs/submitting.md``.
"""
