"""The dataset of DESIGN §6: one AMASS-style ``.npz`` per sequence plus an index with the split.

Capture ingest (:mod:`favor.capture`) and the synthetic generator write sequences with
:func:`favor.dataset.sequence.write_sequence`; training reads them with
:func:`favor.dataset.sequence.read_sequence`.
"""
