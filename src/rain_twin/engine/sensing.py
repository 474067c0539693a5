"""Sensing: what the engine measures of the world for the log and the observers (contacts).

How /rain<id>/contacts is sampled (the runner records these in the log's scenario metadata as
``contact_period_s``, ``contact_repeat_s``): contacts are sampled every 10 ms, a continuing one
re-logged every 0.25 s, and a release (force 0) logged at the first sample without it.
"""

from __future__ import annotations

CONTACT_PERIOD_S = 0.01
CONTACT_REPEAT_S = 0.25
