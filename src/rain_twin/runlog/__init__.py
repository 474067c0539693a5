"""Logging: the MCAP writer and its topics (writer), the observers that record a run (recorders),
recovering a killed run's log (recovery) and the live view in Foxglove (live)."""
