"""Registers only the fake ``rearrange`` stages (the ingest worker keeps the real ingest stage)."""

from favor.pipeline import register
from tests.integration.fake_stages import FAKES

for _name in ("grounding", "keyframe", "inbetween"):
    register(_name)(FAKES[_name])
