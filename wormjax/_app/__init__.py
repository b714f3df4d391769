"""Internal: the ``wormjax`` command, its configuration files, results folders and
figures (everything that touches the disk). Not part of the public API."""
