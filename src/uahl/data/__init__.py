"""Data layer: the Recording type, ReV-StED readers/writers, validation, sync, splits, windows.

``uahl.data.windows`` (torch) is not imported here, so that file I/O stays light.
"""

from uahl.data.io import load_dataset, read_recording
from uahl.data.io_write import write_canonical, write_revsted
from uahl.data.recording import Recording, Scenario
from uahl.data.resample import resample

__all__ = [
    "Recording",
    "Scenario",
    "load_dataset",
    "resample",
    "read_recording",
    "write_canonical",
    "write_revsted",
]
