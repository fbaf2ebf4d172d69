"""Training the paper's nets and the recipe that makes an entry: patch generation (``dataset_gen``), the
training loop (``train`` with ``data``, ``step``, ``distributed``, ``losses``, ``plots``, ``bench``), the
settings (``config``: the nets' training and the named presets; ``recipe``: the retrain recipes) and the
resumable recipe runner (``retrain``, ``python -m s23dr.training.retrain``). Nothing here is shipped."""
