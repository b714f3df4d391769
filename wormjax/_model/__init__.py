"""Internal: the drive's parameters, presets and geometry, its mesh and contact laws, and
the matrices they assemble into (parameters -> matrices). Not part of the public API."""
