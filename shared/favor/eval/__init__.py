"""Evaluations that span several stages or bodies (the held-out check: :mod:`favor.eval.heldout`)."""
