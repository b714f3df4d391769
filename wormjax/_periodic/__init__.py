"""Internal: period maps, periodic orbits, Floquet stability, shooting, continuation and
the operating state (step -> period maps -> response). Not part of the public API."""
