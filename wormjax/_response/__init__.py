"""Internal: the drive's channels and its response, the run from rest and the operating
state (scans and period maps -> response). Not part of the public API."""
