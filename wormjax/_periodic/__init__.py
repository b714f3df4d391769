"""Internal: period maps, periodic orbits, Floquet stability, Newton shooting and
continuation of a linear time-periodic system (step -> period maps). Not part of the
public API."""
