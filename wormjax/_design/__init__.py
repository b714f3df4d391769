"""Internal: metrics of a response, sweeps, tuning, the speed response and the devices
they run on (response -> metrics -> grad / vmap / optax). Not part of the public API."""
