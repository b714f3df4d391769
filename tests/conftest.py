"""The test suite keeps no compiled programs on disk unless WORMJAX_CACHE_DIR names a folder
(the command line's default is the user's cache folder)."""

import os

os.environ.setdefault("WORMJAX_CACHE_DIR", "off")
