"""Capture ingest: motion-capture recordings in, fitted body sequences out
(docs/contracts.md#pipeline, #dataset-sequence).

The pipeline, one module per step: a reader (:mod:`favor.capture.readers`) turns a file into a
:class:`~favor.capture.types.MarkerCapture` (or, for AMASS / favor.motion files, body parameters
directly); a marker map (:mod:`favor.capture.markers`) ties labels to body-surface landmarks
(:mod:`favor.capture.landmarks`); the body fit (:mod:`favor.capture.fit`) gives a
:class:`~favor.capture.types.FittedSequence`; marker groups become rigid objects
(:mod:`favor.capture.objects`), grasp and release are found (:mod:`favor.capture.events`), grasp
frames are refined with the keyframe losses, and :mod:`favor.capture.ingest` writes the dataset
sequence (:mod:`favor.dataset.sequence`) and the ``favor.ingest-report/v1``.
"""
