"""Internal: the Newmark step operator and the scans over it, with their channels and
reductions (matrices -> step -> scans). Not part of the public API."""
