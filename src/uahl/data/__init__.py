"""Data layer: the Recording type, ReV-StED readers/writers, validation, sync, splits, windows."""

from uahl.data.recording import Recording, Scenario

__all__ = ["Recording", "Scenario"]
