"""Registers the fake stages with :mod:`favor.pipeline` (workers import it when configured to)."""

from favor.pipeline import register
from tests.integration.fake_stages import FAKES

for _name, _fn in FAKES.items():
    register(_name)(_fn)
