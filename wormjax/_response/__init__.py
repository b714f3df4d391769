"""Internal: the drive's channels and its response, and the run from rest (scans ->
response). Not part of the public API."""
