"""The dataset (docs/contracts.md#dataset-sequence): one AMASS-style ``.npz`` per sequence plus an index with the split.

Capture ingest (:mod:`favor.capture`) and the synthetic generator write sequences with
:func:`favor.dataset.sequence.write_sequence`; training reads them with
:func:`favor.dataset.sequence.read_sequence`.

:mod:`favor.dataset.convert` turns a ``favor.motion/v1`` document into a sequence,
:mod:`favor.dataset.index` writes ``DIR/index.json`` (``favor dataset build``) and
:mod:`favor.dataset.stats` summarizes it (``favor dataset stats``).
"""
