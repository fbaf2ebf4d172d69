"""From a trained entry to a leaderboard score: a lean submission repo, a rehearsal of the
harness that runs it, and the push.

    python -m s23dr.submit build --out DIR [--weights W] [--wheels] [--python-version 3.10]
    python -m s23dr.submit check DIR --data SRC [--bare [--image runner|minimal|lean]] [--python PY] [--variant 2025|2026] [--time-limit S]
    python -m s23dr.submit push DIR --repo OWNER/NAME [--private]

One module a concern:

- ``build``    the lean model repo: ``script.py``, the code the entry imports, the weights, a
               ``requirements.txt`` of the runtime's packages, the model card;
- ``wheels``   ``packages/``: the wheels of every runtime dependency but torch and of their
               closure, markers evaluated for the target interpreter and platform, proven by an
               install into a fresh target environment that holds only pip;
- ``seccomp``  the runner's network filter (raw BPF through ``prctl``), a launcher that execs
               the command under it;
- ``sandbox``  what the runner does to the process: the seccomp filter (or, where it cannot be
               installed, an ``LD_PRELOAD`` shim, ``socket_kit.c``, or a Python-level guard), a
               fresh ``HOME``, a kill at the time limit;
- ``image``    the images a rehearsal lays out: the runner's (``runner_image.txt``), the minimal
               one (interpreter and pip) and a lean one; where their interpreters are;
- ``bare``     a fresh environment laid out as an image, for every rehearsal;
- ``check``    the rehearsal: DIR as ``output_path``, SRC laid out as ``/tmp/data``, the report;
- ``push``     ``huggingface_hub`` ``create_repo`` + ``upload_folder`` (weights and wheels as LFS).

How the harness runs an entry is in ``docs/hoho_format.md`` §4 and ``docs/submitting.md``.
"""
