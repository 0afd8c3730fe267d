"""ReV-StED-shaped vehicle simulator: the embedded benchmark dataset."""
